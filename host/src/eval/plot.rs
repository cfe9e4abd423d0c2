//! The run's two plots as SVG (plotters): SR / CR bars by category and horizon, and time per
//! step against the step index (the paper's per-round latency figure).

use super::report::Report;
use crate::diagnostic::Diagnostic;
use crate::task::{HorizonClass, TaskCategory};
use plotters::prelude::*;
use std::path::Path;

const GROUPS: [(TaskCategory, Option<HorizonClass>, &str); 7] = [
    (TaskCategory::Simple, Some(HorizonClass::Short), "simple short"),
    (TaskCategory::Simple, Some(HorizonClass::Medium), "simple medium"),
    (TaskCategory::Simple, Some(HorizonClass::Long), "simple long"),
    (TaskCategory::Dynamic, Some(HorizonClass::Short), "dynamic short"),
    (TaskCategory::Dynamic, Some(HorizonClass::Medium), "dynamic medium"),
    (TaskCategory::Dynamic, Some(HorizonClass::Long), "dynamic long"),
    (TaskCategory::Simple, None, "all"),
];

/// A plotting error as a diagnostic of the file being drawn.
fn failed<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> Diagnostic + '_ {
    move |e| Diagnostic::file(path.display(), format!("plotting: {e}"))
}

/// SR and CR bars, one pair per (category, horizon) cell and one for the whole suite.
pub fn sr_cr_bars(report: &Report, path: &Path) -> Result<(), Diagnostic> {
    let root = SVGBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(failed(path))?;
    let title = format!("{} on {}: SR and CR (%)", report.model, report.suite);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(0f64..GROUPS.len() as f64, 0f64..105f64)
        .map_err(failed(path))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(GROUPS.len() * 2 + 1)
        .x_label_formatter(&|x| {
            let i = x.floor() as usize;
            if (x - x.floor() - 0.5).abs() < 0.01 && i < GROUPS.len() { GROUPS[i].2.to_string() } else { String::new() }
        })
        .y_desc("percent")
        .draw()
        .map_err(failed(path))?;
    let values: Vec<(f64, f64)> = GROUPS
        .iter()
        .map(|(c, h, _)| {
            let cell = match h {
                Some(h) => report.cell(*c, *h),
                None => &report.overall,
            };
            (cell.sr, cell.cr)
        })
        .collect();
    // SR bars on the left half of each group, CR bars on the right half.
    for (name, color, left, pick) in [("SR", BLUE, 0.12, 0), ("CR", GREEN, 0.52, 1)] {
        let style = color.mix(0.75).filled();
        let bars = values.iter().enumerate().map(|(i, (sr, cr))| {
            let top = if pick == 0 { *sr } else { *cr };
            Rectangle::new([(i as f64 + left, 0.0), (i as f64 + left + 0.36, top)], style)
        });
        chart
            .draw_series(bars)
            .map_err(failed(path))?
            .label(name)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], style));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()
        .map_err(failed(path))?;
    root.present().map_err(failed(path))
}

/// Mean time per step (total, prefill, decode) against the step index.
pub fn step_time(report: &Report, path: &Path) -> Result<(), Diagnostic> {
    let root = SVGBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(failed(path))?;
    let points = &report.by_step_index;
    let last = points.len().max(1) as f64 + 0.5;
    let top = points.iter().map(|p| p.total_ms / 1e3).fold(0.0, f64::max).max(1e-3) * 1.15;
    let title = format!("{} on {}: time per step", report.model, report.suite);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(54)
        .build_cartesian_2d(0.5f64..last, 0f64..top)
        .map_err(failed(path))?;
    chart.configure_mesh().x_desc("step").y_desc("seconds (mean over episodes)").draw().map_err(failed(path))?;
    type Phase = fn(&super::report::StepIndexCost) -> f64;
    let series: [(&str, RGBColor, Phase); 3] =
        [("total", BLACK, |p| p.total_ms), ("prefill", BLUE, |p| p.prefill_ms), ("decode", RED, |p| p.decode_ms)];
    for (name, color, value) in series {
        let line: Vec<(f64, f64)> = points.iter().map(|p| (p.step as f64, value(p) / 1e3)).collect();
        chart
            .draw_series(LineSeries::new(line.clone(), color.stroke_width(2)))
            .map_err(failed(path))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], color.stroke_width(2)));
        chart.draw_series(line.iter().map(|&p| Circle::new(p, 3, color.filled()))).map_err(failed(path))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()
        .map_err(failed(path))?;
    root.present().map_err(failed(path))
}
