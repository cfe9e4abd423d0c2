//! The loss curves of a fine-tuning run as SVG (plotters): training loss per checkpoint
//! interval and held-out loss, against optimizer steps.

use super::LossPoint;
use crate::diagnostic::Diagnostic;
use plotters::prelude::*;
use std::path::Path;

/// Draw `curve` into `path`.
pub fn loss_curves(curve: &[LossPoint], title: &str, path: &Path) -> Result<(), Diagnostic> {
    let failed = |e: &dyn std::fmt::Display| Diagnostic::file(path.display(), format!("plotting: {e}"));
    let root = SVGBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| failed(&e))?;
    let last = curve.iter().map(|p| p.step).max().unwrap_or(1).max(1) as f64;
    let values = curve.iter().flat_map(|p| [p.train, p.held_out]).flatten();
    let top = values.fold(0.0, f64::max).max(1e-3) * 1.1;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(54)
        .build_cartesian_2d(0f64..last, 0f64..top)
        .map_err(|e| failed(&e))?;
    chart
        .configure_mesh()
        .x_desc("optimizer steps")
        .y_desc("loss (nats per reply token)")
        .draw()
        .map_err(|e| failed(&e))?;
    type Pick = fn(&LossPoint) -> Option<f64>;
    let series: [(&str, RGBColor, Pick); 2] = [("train", BLUE, |p| p.train), ("held out", RED, |p| p.held_out)];
    for (name, color, value) in series {
        let line: Vec<(f64, f64)> = curve.iter().filter_map(|p| Some((p.step as f64, value(p)?))).collect();
        chart
            .draw_series(LineSeries::new(line.clone(), color.stroke_width(2)))
            .map_err(|e| failed(&e))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], color.stroke_width(2)));
        chart.draw_series(line.iter().map(|&p| Circle::new(p, 3, color.filled()))).map_err(|e| failed(&e))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()
        .map_err(|e| failed(&e))?;
    root.present().map_err(|e| failed(&e))
}
