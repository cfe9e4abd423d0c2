//! Perception at the home pose: open-vocabulary 2-D detection, depth and deprojection.
//!
//! Query matching: the query is lower-cased, punctuation becomes spaces, articles (the, a, an,
//! some, any, all) are dropped and every word is made singular ("blocks" -> "block",
//! "boxes" -> "box"). An object matches when every remaining query word is one of its name's
//! words or one of its category's aliases (block/cube, box/bin/tote, plate/dish,
//! drawer/cabinet, stain/dirty/area/dirt/spill/mess, ...). So "block" matches all blocks,
//! "blue block" only blue ones, "dirty area" the stains.
//!
//! A drawer shows as two detections: label "<name>" (the closed cabinet, or, when the drawer
//! is open, the exposed open tray: its box centre deprojects onto the tray floor, which is
//! where `put` drops things inside) and label "<name> handle" (the handle, where `open` and
//! `close` grasp). Query "drawer" returns both; "handle" or "drawer handle" only the handle.
//!
//! Visibility: an object is detected when at least 20% of its top face is seen from the
//! camera (so one >80% covered by what rests on it, or inside a closed drawer, is not) and
//! its box is not empty after clipping to the image. The held object is never seen.

use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::body::{Part, PartKind};
use crate::camera::CameraInfo;
use crate::error::SimError;
use crate::geometry::Prism;
use crate::scene::Category;
use crate::world::World;

/// One 2-D detection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// The object's name (for drawers also "<name> handle"); the planner chooses by it.
    pub label: String,
    /// Confidence in [0.5, 1.0]; lower when the object is partly hidden.
    pub score: f64,
    /// Box [x0, y0, x1, y1] in pixels, x0 < x1, y0 < y1, clipped to the image.
    pub bbox: [f64; 4],
}

impl Detection {
    /// Centre pixel (u, v) of the box: what the skills deproject.
    pub fn centre(&self) -> (f64, f64) {
        ((self.bbox[0] + self.bbox[2]) / 2.0, (self.bbox[1] + self.bbox[3]) / 2.0)
    }
}

/// Probability that a visible object is missing from one detect call (noisy trials).
pub const MISS_RATE: f64 = 0.10;
/// Probability that a detect call adds a false positive (noisy trials).
pub const FALSE_POSITIVE_RATE: f64 = 0.05;
/// Maximum box jitter per coordinate, pixels (noisy trials).
pub const BOX_JITTER_PX: f64 = 3.0;

const ARTICLES: &[&str] = &["the", "a", "an", "some", "any", "all", "of"];

fn singular(w: &str) -> String {
    let w = if w == "grey" { "gray" } else { w };
    for suffix in ["xes", "ches", "shes", "sses"] {
        if let Some(stem) = w.strip_suffix(suffix) {
            return format!("{stem}{}", &suffix[..suffix.len() - 2]);
        }
    }
    if w.len() > 3 && w.ends_with('s') && !w.ends_with("ss") {
        return w[..w.len() - 1].to_string();
    }
    w.to_string()
}

/// Normalised query words (lower case, no articles, singular).
pub fn query_words(query: &str) -> Vec<String> {
    query
        .to_lowercase()
        .split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty() && !ARTICLES.contains(w))
        .map(singular)
        .collect()
}

fn terms(name: &str, category: Category, handle: bool) -> Vec<String> {
    let mut t = query_words(name);
    t.extend(category.aliases().iter().map(|a| a.to_string()));
    if handle {
        t.push("handle".into());
    }
    t
}

/// Whether `query` matches an object part with this name and category.
pub fn matches(query: &str, name: &str, category: Category, handle: bool) -> bool {
    let q = query_words(query);
    if q.is_empty() {
        return false;
    }
    let t = terms(name, category, handle);
    // A drawer body is not a "handle"; a handle is found by "handle" or the drawer's words.
    q.iter().all(|w| t.contains(w))
}

fn hash01(s: &str) -> f64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    (h >> 11) as f64 / (1u64 << 53) as f64
}

impl World {
    /// The prism a detection of (body, part) covers.
    fn detection_prism(&self, body: usize, kind: PartKind) -> Option<Prism> {
        let b = &self.bodies[body];
        match kind {
            PartKind::Handle => b.handle_prism(),
            PartKind::Tray => b.tray_prism(),
            PartKind::Main => Some(b.main_prism()),
        }
    }

    /// Fraction of a prism's top face seen from the camera, and its clipped image box.
    fn visibility(&self, parts: &[Part], body: usize, kind: PartKind, prism: &Prism) -> (f64, Option<[f64; 4]>) {
        let cam = CameraInfo::home();
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for (x, y) in prism.fp.outline() {
            for z in [prism.z0, prism.z1] {
                if let Some((u, v, _)) = cam.project([x, y, z]) {
                    lo = [lo[0].min(u), lo[1].min(v)];
                    hi = [hi[0].max(u), hi[1].max(v)];
                }
            }
        }
        let (w, h) = (cam.width as f64, cam.height as f64);
        let bbox = [lo[0].max(0.0), lo[1].max(0.0), hi[0].min(w - 1.0), hi[1].min(h - 1.0)];
        let bbox = (bbox[2] - bbox[0] >= 2.0 && bbox[3] - bbox[1] >= 2.0).then_some(bbox);
        let samples = prism.fp.samples(7, 0.001);
        let mut seen = 0usize;
        for &(x, y) in &samples {
            let p = [x, y, prism.z1];
            let Some((u, v, depth)) = cam.project(p) else {
                continue;
            };
            if !cam.in_image(u, v) {
                continue;
            }
            let (o, d) = cam.ray(u, v);
            let (t, hit, _, _) = self.cast(parts, o, d);
            let occluded = t < depth - 1e-4 && hit.is_some_and(|(hb, hk)| !(hb == body && hk == kind));
            if !occluded {
                seen += 1;
            }
        }
        (seen as f64 / samples.len().max(1) as f64, bbox)
    }

    /// Every visible object part matching `query`, noise-free, in scene order.
    pub(crate) fn detect_exact(&self, query: &str) -> Vec<(usize, Detection)> {
        let parts = self.parts(&[]);
        let held = self.held_members();
        let mut out = Vec::new();
        for (i, b) in self.bodies.iter().enumerate() {
            if held.contains(&i) {
                continue;
            }
            let mut candidates = vec![];
            if b.category == Category::Drawer {
                let body_kind = if b.drawer_is_open() { PartKind::Tray } else { PartKind::Main };
                candidates.push((body_kind, b.name.clone(), false));
                candidates.push((PartKind::Handle, format!("{} handle", b.name), true));
            } else {
                candidates.push((PartKind::Main, b.name.clone(), false));
            }
            for (kind, label, handle) in candidates {
                if !matches(query, &b.name, b.category, handle) {
                    continue;
                }
                let Some(prism) = self.detection_prism(i, kind) else {
                    continue;
                };
                let (frac, bbox) = self.visibility(&parts, i, kind, &prism);
                let Some(bbox) = bbox else { continue };
                if frac < 0.2 {
                    continue;
                }
                let score = 0.6 + 0.35 * frac + 0.05 * hash01(&label);
                let bbox = bbox.map(|v| v.round());
                out.push((i, Detection { label, score: (score * 1000.0).round() / 1000.0, bbox }));
            }
        }
        out
    }

    /// The noise-free detections `detect` would start from (ground truth for tests and
    /// metrics; consumes no randomness).
    pub fn detect_ground_truth(&self, query: &str) -> Vec<Detection> {
        let mut out: Vec<Detection> = self.detect_exact(query).into_iter().map(|(_, d)| d).collect();
        out.sort_by(|a, b| b.score.total_cmp(&a.score));
        out
    }

    /// Open-vocabulary 2-D detection at the home camera: every visible object matching the
    /// query, best score first (empty when nothing matches). Noisy for seeds other than 0.
    pub fn detect(&mut self, query: &str) -> Vec<Detection> {
        let exact = self.detect_exact(query);
        let mut out: Vec<Detection> = Vec::with_capacity(exact.len() + 1);
        if self.seed == 0 {
            out = exact.into_iter().map(|(_, d)| d).collect();
        } else {
            for (_, mut d) in exact {
                let missed = self.rng.random_bool(MISS_RATE);
                let jit: [f64; 4] = std::array::from_fn(|_| self.rng.random_range(-BOX_JITTER_PX..=BOX_JITTER_PX));
                let ds = self.rng.random_range(-0.04..=0.04);
                if missed {
                    continue;
                }
                let b = d.bbox;
                let x0 = (b[0] + jit[0]).round().clamp(0.0, 638.0);
                let y0 = (b[1] + jit[1]).round().clamp(0.0, 478.0);
                let x1 = (b[2] + jit[2]).round().clamp(x0 + 1.0, 639.0);
                let y1 = (b[3] + jit[3]).round().clamp(y0 + 1.0, 479.0);
                d.bbox = [x0, y0, x1, y1];
                d.score = ((d.score + ds).clamp(0.5, 1.0) * 1000.0).round() / 1000.0;
                out.push(d);
            }
            if self.rng.random_bool(FALSE_POSITIVE_RATE)
                && let Some(fp) = self.false_positive(query, &out)
            {
                out.push(fp);
            }
        }
        out.sort_by(|a, b| b.score.total_cmp(&a.score));
        out
    }

    /// A plausible wrong detection: a small box on empty table, labelled like the query.
    fn false_positive(&mut self, query: &str, existing: &[Detection]) -> Option<Detection> {
        let words = query_words(query);
        let known = [
            Category::Block,
            Category::Bowl,
            Category::Box,
            Category::Plate,
            Category::Drawer,
            Category::Button,
            Category::Stain,
        ];
        let category = known.iter().find(|c| words.iter().any(|w| c.aliases().contains(&w.as_str())))?;
        let label = if *category == Category::Stain { "stain".to_string() } else { words.join(" ") };
        let parts = self.parts(&[]);
        let cam = CameraInfo::home();
        for _ in 0..20 {
            let size = self.rng.random_range(18.0..=34.0f64).round();
            let u0 = self.rng.random_range(10.0..(630.0 - size)).round();
            let v0 = self.rng.random_range(10.0..(470.0 - size)).round();
            let bbox = [u0, v0, u0 + size, v0 + size];
            let clear = [
                (u0, v0),
                (u0 + size, v0),
                (u0, v0 + size),
                (u0 + size, v0 + size),
                (u0 + size / 2.0, v0 + size / 2.0),
            ]
            .iter()
            .all(|&(u, v)| {
                let (o, d) = cam.ray(u, v);
                self.cast(&parts, o, d).1.is_none()
            });
            let apart = existing
                .iter()
                .all(|e| bbox[0] > e.bbox[2] || bbox[2] < e.bbox[0] || bbox[1] > e.bbox[3] || bbox[3] < e.bbox[1]);
            if clear && apart {
                let score = (self.rng.random_range(0.5..0.7f64) * 1000.0).round() / 1000.0;
                return Some(Detection { label, score, bbox });
            }
        }
        None
    }

    fn check_pixel(&self, u: f64, v: f64) -> Result<(), SimError> {
        if !u.is_finite() || !v.is_finite() {
            return Err(SimError::NotFinite(format!("pixel ({u}, {v}) is not finite")));
        }
        if !CameraInfo::home().in_image(u, v) {
            return Err(SimError::OutOfImage(format!(
                "pixel ({u:.1}, {v:.1}) is outside the 640x480 image (u in [0, 640), v in [0, 480))"
            )));
        }
        Ok(())
    }

    /// Depth at pixel (u, v): metres along the optical axis to the first surface (ray cast at
    /// the home camera, current scene).
    pub fn depth_at(&self, u: f64, v: f64) -> Result<f64, SimError> {
        self.check_pixel(u, v)?;
        let (o, d) = CameraInfo::home().ray(u, v);
        Ok(self.cast(&self.parts(&[]), o, d).0)
    }

    /// The robot-frame point seen at pixel (u, v): depth there, deprojected.
    pub fn pixel_to_point(&self, u: f64, v: f64) -> Result<[f64; 3], SimError> {
        let z = self.depth_at(u, v)?;
        Ok(CameraInfo::home().deproject(u, v, z))
    }

    /// Full depth map, row-major, 640 x 480, metres (f32), pixel centres at integer (u, v).
    pub fn depth_map(&self) -> Vec<f32> {
        let cam = CameraInfo::home();
        let parts = self.parts(&[]);
        let mut out = Vec::with_capacity((cam.width * cam.height) as usize);
        for v in 0..cam.height {
            for u in 0..cam.width {
                let (o, d) = cam.ray(u as f64, v as f64);
                out.push(self.cast(&parts, o, d).0 as f32);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn query_normalisation() {
        assert_eq!(query_words("The Blue Blocks!"), vec!["blue", "block"]);
        assert_eq!(query_words("boxes"), vec!["box"]);
        assert!(matches("blocks", "red block", Category::Block, false));
        assert!(matches("red block", "red block", Category::Block, false));
        assert!(!matches("blue block", "red block", Category::Block, false));
        assert!(!matches("red block", "red bowl", Category::Bowl, false));
        assert!(matches("the box", "box", Category::Box, false));
        assert!(matches("dirty area", "coffee stain", Category::Stain, false));
        assert!(matches("drawer", "drawer", Category::Drawer, true));
        assert!(!matches("drawer handle", "drawer", Category::Drawer, false));
        assert!(!matches("", "drawer", Category::Drawer, false));
        assert!(!matches("glass", "red block", Category::Block, false));
    }
}
