//! Camera image rendering: a ray-cast, flat-shaded colour view from the home camera, with
//! detection boxes and labels drawn on top (embedded-graphics mono font), encoded as PNG.

use embedded_graphics::mono_font::MonoTextStyle;
use embedded_graphics::mono_font::ascii::FONT_6X10;
use embedded_graphics::pixelcolor::Rgb888;
use embedded_graphics::prelude::*;
use embedded_graphics::primitives::{PrimitiveStyle, Rectangle};
use embedded_graphics::text::{Baseline, Text};

use crate::body::PartKind;
use crate::camera::CameraInfo;
use crate::perception::Detection;
use crate::scene::Category;
use crate::world::World;

/// Table top colour.
const TABLE: [u8; 3] = [214, 196, 160];

/// An RGB8 frame buffer that embedded-graphics can draw into.
struct Canvas {
    width: u32,
    height: u32,
    buf: Vec<u8>,
}

impl Canvas {
    fn set(&mut self, x: i32, y: i32, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            let i = 3 * (y as usize * self.width as usize + x as usize);
            self.buf[i..i + 3].copy_from_slice(&c);
        }
    }
}

impl OriginDimensions for Canvas {
    fn size(&self) -> Size {
        Size::new(self.width, self.height)
    }
}

impl DrawTarget for Canvas {
    type Color = Rgb888;
    type Error = std::convert::Infallible;

    fn draw_iter<I>(&mut self, pixels: I) -> Result<(), Self::Error>
    where
        I: IntoIterator<Item = Pixel<Self::Color>>,
    {
        for Pixel(p, c) in pixels {
            self.set(p.x, p.y, [c.r(), c.g(), c.b()]);
        }
        Ok(())
    }
}

fn scale(c: [u8; 3], f: f64) -> [u8; 3] {
    c.map(|v| (v as f64 * f).round().clamp(0.0, 255.0) as u8)
}

fn mix(a: [u8; 3], b: [u8; 3], t: f64) -> [u8; 3] {
    std::array::from_fn(|i| (a[i] as f64 * (1.0 - t) + b[i] as f64 * t).round() as u8)
}

/// Box colours cycled over detections.
const BOX_COLORS: [[u8; 3]; 6] =
    [[0, 230, 0], [255, 60, 200], [0, 200, 255], [255, 150, 0], [250, 250, 0], [255, 255, 255]];

impl World {
    /// Renders the home camera view (640x480 RGB PNG) with `detections` drawn as labelled
    /// boxes. Colours: each object's scene colour, sides darker, container insides shaded,
    /// a pressed button darker, a wiped stain faded toward the table colour.
    pub fn render_png(&self, detections: &[Detection]) -> Vec<u8> {
        let cam = CameraInfo::home();
        let parts = self.parts(&[]);
        let mut canvas =
            Canvas { width: cam.width, height: cam.height, buf: vec![0; (cam.width * cam.height * 3) as usize] };
        for v in 0..cam.height {
            for u in 0..cam.width {
                let (o, d) = cam.ray(u as f64, v as f64);
                let (t, hit, normal, in_cavity) = self.cast(&parts, o, d);
                let mut c = match hit {
                    None => TABLE,
                    Some((bi, kind)) => {
                        let b = &self.bodies[bi];
                        let mut c = if kind == PartKind::Handle { [70, 70, 75] } else { b.rgb };
                        if b.category == Category::Button && b.pressed {
                            c = scale(c, 0.6);
                        }
                        if let Some(s) = &b.stain {
                            c = mix(c, TABLE, s.fraction().min(1.0) * 0.85);
                        }
                        if kind == PartKind::Tray {
                            c = scale(c, 0.9);
                        }
                        if in_cavity {
                            c = scale(c, 0.8);
                        }
                        if normal[2] < 0.5 {
                            c = scale(c, 0.7);
                        }
                        c
                    }
                };
                // Slight depth cue: nearer is brighter.
                c = scale(c, (1.08 - 0.4 * (t - 0.25)).clamp(0.85, 1.1));
                canvas.set(u as i32, v as i32, c);
            }
        }
        for (k, det) in detections.iter().enumerate() {
            let col = BOX_COLORS[k % BOX_COLORS.len()];
            let color = Rgb888::new(col[0], col[1], col[2]);
            let [x0, y0, x1, y1] = det.bbox;
            let w = (x1 - x0).max(1.0) as u32;
            let h = (y1 - y0).max(1.0) as u32;
            let _ = Rectangle::new(Point::new(x0 as i32, y0 as i32), Size::new(w, h))
                .into_styled(PrimitiveStyle::with_stroke(color, 2))
                .draw(&mut canvas);
            let text = format!("{} {:.2}", det.label, det.score);
            let tw = 6 * text.len() as i32 + 2;
            let ty = if y0 >= 11.0 { y0 as i32 - 11 } else { y0 as i32 + 2 };
            let tx = (x0 as i32).min(cam.width as i32 - tw).max(0);
            let _ = Rectangle::new(Point::new(tx, ty), Size::new(tw as u32, 11))
                .into_styled(PrimitiveStyle::with_fill(Rgb888::BLACK))
                .draw(&mut canvas);
            let style = MonoTextStyle::new(&FONT_6X10, color);
            let _ = Text::with_baseline(&text, Point::new(tx + 1, ty), style, Baseline::Top).draw(&mut canvas);
        }
        encode_png(cam.width, cam.height, &canvas.buf)
    }
}

/// Encodes an RGB8 buffer as PNG.
fn encode_png(width: u32, height: u32, rgb: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        // Writing into a Vec cannot fail for a buffer of the declared size.
        if let Ok(mut w) = enc.write_header() {
            let _ = w.write_image_data(rgb);
        }
    }
    out
}
