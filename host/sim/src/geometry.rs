//! Small geometry kernel: footprints (yawed rectangles and circles), vertical prisms with an
//! optional open cavity (bowls, boxes, drawer trays), ray casting and point queries.
//!
//! Everything in the world is a vertical prism: a footprint extruded from `z0` to `z1`. That is
//! exact for cuboids with a yaw and for upright cylinders, which is all the scene model has.

/// A 3-D point or vector in the robot frame (metres).
pub(crate) type V3 = [f64; 3];

/// Rotates a 2-D vector by `yaw` radians (counter-clockwise seen from above).
pub(crate) fn rot(x: f64, y: f64, yaw: f64) -> (f64, f64) {
    let (s, c) = yaw.sin_cos();
    (c * x - s * y, s * x + c * y)
}

/// The 2-D shape an object covers on the table, seen from above.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Footprint {
    /// A rectangle centred at (cx, cy), half sizes hx, hy along its local axes, rotated by yaw.
    Rect { cx: f64, cy: f64, yaw: f64, hx: f64, hy: f64 },
    /// A disc centred at (cx, cy).
    Circle { cx: f64, cy: f64, r: f64 },
}

impl Footprint {
    /// The centre point.
    pub(crate) fn centre(&self) -> (f64, f64) {
        match *self {
            Footprint::Rect { cx, cy, .. } | Footprint::Circle { cx, cy, .. } => (cx, cy),
        }
    }

    /// Area in square metres.
    pub(crate) fn area(&self) -> f64 {
        match *self {
            Footprint::Rect { hx, hy, .. } => 4.0 * hx * hy,
            Footprint::Circle { r, .. } => std::f64::consts::PI * r * r,
        }
    }

    /// Largest distance from the centre to the outline.
    pub(crate) fn radius(&self) -> f64 {
        match *self {
            Footprint::Rect { hx, hy, .. } => hx.hypot(hy),
            Footprint::Circle { r, .. } => r,
        }
    }

    /// The same shape grown (positive `d`) or shrunk (negative `d`) by `d` on every side.
    pub(crate) fn grown(&self, d: f64) -> Footprint {
        match *self {
            Footprint::Rect { cx, cy, yaw, hx, hy } => {
                Footprint::Rect { cx, cy, yaw, hx: (hx + d).max(1e-4), hy: (hy + d).max(1e-4) }
            }
            Footprint::Circle { cx, cy, r } => Footprint::Circle { cx, cy, r: (r + d).max(1e-4) },
        }
    }

    /// Horizontal distance from (x, y) to the footprint (0 inside).
    pub(crate) fn distance(&self, x: f64, y: f64) -> f64 {
        match *self {
            Footprint::Rect { cx, cy, yaw, hx, hy } => {
                let (lx, ly) = rot(x - cx, y - cy, -yaw);
                let dx = (lx.abs() - hx).max(0.0);
                let dy = (ly.abs() - hy).max(0.0);
                dx.hypot(dy)
            }
            Footprint::Circle { cx, cy, r } => ((x - cx).hypot(y - cy) - r).max(0.0),
        }
    }

    /// Whether (x, y) lies inside the footprint grown by `tol`.
    pub(crate) fn contains(&self, x: f64, y: f64, tol: f64) -> bool {
        match *self {
            Footprint::Rect { cx, cy, yaw, hx, hy } => {
                let (lx, ly) = rot(x - cx, y - cy, -yaw);
                lx.abs() <= hx + tol && ly.abs() <= hy + tol
            }
            Footprint::Circle { cx, cy, r } => (x - cx).hypot(y - cy) <= r + tol,
        }
    }

    /// Points of a regular `n` x `n` grid over the footprint shrunk by `inset`, plus the centre.
    pub(crate) fn samples(&self, n: usize, inset: f64) -> Vec<(f64, f64)> {
        let f = self.grown(-inset);
        let mut out = vec![self.centre()];
        let n = n.max(2);
        for i in 0..n {
            for j in 0..n {
                let a = -1.0 + 2.0 * i as f64 / (n - 1) as f64;
                let b = -1.0 + 2.0 * j as f64 / (n - 1) as f64;
                match f {
                    Footprint::Rect { cx, cy, yaw, hx, hy } => {
                        let (dx, dy) = rot(a * hx, b * hy, yaw);
                        out.push((cx + dx, cy + dy));
                    }
                    Footprint::Circle { cx, cy, r } => {
                        if a * a + b * b <= 1.0 + 1e-9 {
                            out.push((cx + a * r, cy + b * r));
                        }
                    }
                }
            }
        }
        out
    }

    /// Outline points: the 4 corners of a rectangle, 24 points around a circle.
    pub(crate) fn outline(&self) -> Vec<(f64, f64)> {
        match *self {
            Footprint::Rect { cx, cy, yaw, hx, hy } => [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)]
                .iter()
                .map(|&(a, b)| {
                    let (dx, dy) = rot(a * hx, b * hy, yaw);
                    (cx + dx, cy + dy)
                })
                .collect(),
            Footprint::Circle { cx, cy, r } => (0..24)
                .map(|i| {
                    let t = i as f64 * std::f64::consts::TAU / 24.0;
                    (cx + r * t.cos(), cy + r * t.sin())
                })
                .collect(),
        }
    }

    /// Entry and exit ray parameters of the infinite vertical extrusion of the footprint, with
    /// the outward normal at entry. `None` when the ray misses it.
    fn ray_xy(&self, o: V3, d: V3) -> Option<(f64, f64, V3)> {
        match *self {
            Footprint::Rect { cx, cy, yaw, hx, hy } => {
                let (ox, oy) = rot(o[0] - cx, o[1] - cy, -yaw);
                let (dx, dy) = rot(d[0], d[1], -yaw);
                let mut t0 = f64::NEG_INFINITY;
                let mut t1 = f64::INFINITY;
                let mut n = [0.0, 0.0, 0.0];
                for (oo, dd, h, axis) in [(ox, dx, hx, 0usize), (oy, dy, hy, 1usize)] {
                    if dd.abs() < 1e-12 {
                        if oo.abs() > h {
                            return None;
                        }
                        continue;
                    }
                    let (mut a, mut b) = ((-h - oo) / dd, (h - oo) / dd);
                    let mut sign = -1.0;
                    if a > b {
                        std::mem::swap(&mut a, &mut b);
                        sign = 1.0;
                    }
                    if a > t0 {
                        t0 = a;
                        let (lx, ly) = if axis == 0 { (sign, 0.0) } else { (0.0, sign) };
                        let (wx, wy) = rot(lx, ly, yaw);
                        n = [wx, wy, 0.0];
                    }
                    t1 = t1.min(b);
                }
                (t0 <= t1).then_some((t0, t1, n))
            }
            Footprint::Circle { cx, cy, r } => {
                let (ox, oy) = (o[0] - cx, o[1] - cy);
                let a = d[0] * d[0] + d[1] * d[1];
                let c = ox * ox + oy * oy - r * r;
                if a < 1e-18 {
                    return (c <= 0.0).then_some((f64::NEG_INFINITY, f64::INFINITY, [0.0; 3]));
                }
                let b = 2.0 * (ox * d[0] + oy * d[1]);
                let disc = b * b - 4.0 * a * c;
                if disc < 0.0 {
                    return None;
                }
                let s = disc.sqrt();
                let t0 = (-b - s) / (2.0 * a);
                let t1 = (-b + s) / (2.0 * a);
                let (px, py) = (ox + t0 * d[0], oy + t0 * d[1]);
                let l = px.hypot(py).max(1e-12);
                Some((t0, t1, [px / l, py / l, 0.0]))
            }
        }
    }
}

/// A vertical prism: a footprint extruded from `z0` to `z1`, optionally with an open cavity
/// (an open-topped container: `cavity` footprint, `floor` height of its inner floor).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Prism {
    /// Outer footprint.
    pub fp: Footprint,
    /// Bottom height.
    pub z0: f64,
    /// Top height (rim height for containers).
    pub z1: f64,
    /// Open cavity: inner footprint and inner floor height.
    pub cavity: Option<(Footprint, f64)>,
}

/// Where a ray first meets a prism.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RayHit {
    /// Ray parameter of the hit.
    pub t: f64,
    /// Surface normal at the hit (unit, robot frame).
    pub normal: V3,
    /// Whether the hit is on a container's inner floor or inner wall.
    pub in_cavity: bool,
}

fn slab_z(o: V3, d: V3, z0: f64, z1: f64) -> Option<(f64, f64, f64)> {
    if d[2].abs() < 1e-12 {
        return (o[2] >= z0 && o[2] <= z1).then_some((f64::NEG_INFINITY, f64::INFINITY, 0.0));
    }
    let a = (z0 - o[2]) / d[2];
    let b = (z1 - o[2]) / d[2];
    if a < b { Some((a, b, -1.0)) } else { Some((b, a, 1.0)) }
}

/// Entry/exit parameters of a footprint prism with the entry normal.
fn enter_exit(fp: &Footprint, z0: f64, z1: f64, o: V3, d: V3) -> Option<(f64, f64, V3)> {
    let (a0, a1, an) = fp.ray_xy(o, d)?;
    let (b0, b1, bn) = slab_z(o, d, z0, z1)?;
    let t0 = a0.max(b0);
    let t1 = a1.min(b1);
    if t0 > t1 {
        return None;
    }
    let n = if b0 >= a0 { [0.0, 0.0, bn] } else { an };
    Some((t0, t1, n))
}

impl Prism {
    /// First intersection of the ray `o + t d` (t > 0) with the prism's material surface.
    pub(crate) fn raycast(&self, o: V3, d: V3) -> Option<RayHit> {
        let (t0, t1, n) = enter_exit(&self.fp, self.z0, self.z1, o, d)?;
        if t1 < 1e-9 || t0 < 0.0 {
            return None;
        }
        if let Some((cav, floor)) = self.cavity {
            let p = [o[0] + t0 * d[0], o[1] + t0 * d[1]];
            if n[2] > 0.5 && cav.contains(p[0], p[1], -1e-9) {
                let (_, c1, _) = enter_exit(&cav, floor, self.z1 + 1e-9, o, d)?;
                let z = o[2] + c1 * d[2];
                let normal = if (z - floor).abs() < 1e-7 {
                    [0.0, 0.0, 1.0]
                } else {
                    let l = d[0].hypot(d[1]).max(1e-12);
                    [-d[0] / l, -d[1] / l, 0.0]
                };
                return Some(RayHit { t: c1, normal, in_cavity: true });
            }
        }
        Some(RayHit { t: t0, normal: n, in_cavity: false })
    }

    /// Whether the point is inside the prism's material (not in its open cavity).
    pub(crate) fn contains_solid(&self, p: V3) -> bool {
        if p[2] < self.z0 || p[2] > self.z1 || !self.fp.contains(p[0], p[1], 0.0) {
            return false;
        }
        match self.cavity {
            Some((cav, floor)) => !(p[2] > floor && cav.contains(p[0], p[1], 0.0)),
            None => true,
        }
    }

    /// Height of the upward-facing surface under (x, y): the inner floor over the cavity, the
    /// top (rim) elsewhere; `None` outside the footprint. The bool says "inside the cavity".
    pub(crate) fn surface_at(&self, x: f64, y: f64) -> Option<(f64, bool)> {
        if !self.fp.contains(x, y, 0.0) {
            return None;
        }
        if let Some((cav, floor)) = self.cavity
            && cav.contains(x, y, 0.0)
        {
            return Some((floor, true));
        }
        Some((self.z1, false))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rect_ray_from_above_hits_top() {
        let p = Prism {
            fp: Footprint::Rect { cx: 0.3, cy: 0.0, yaw: 0.3, hx: 0.02, hy: 0.02 },
            z0: 0.0,
            z1: 0.04,
            cavity: None,
        };
        let h = p.raycast([0.3, 0.0, 0.4], [0.0, 0.0, -1.0]).unwrap();
        assert!((h.t - 0.36).abs() < 1e-9);
        assert_eq!(h.normal, [0.0, 0.0, 1.0]);
        assert!(p.raycast([0.4, 0.0, 0.4], [0.0, 0.0, -1.0]).is_none());
    }

    #[test]
    fn cavity_ray_hits_floor_and_solid_excludes_cavity() {
        let p = Prism {
            fp: Footprint::Circle { cx: 0.2, cy: 0.1, r: 0.06 },
            z0: 0.0,
            z1: 0.05,
            cavity: Some((Footprint::Circle { cx: 0.2, cy: 0.1, r: 0.054 }, 0.005)),
        };
        let h = p.raycast([0.2, 0.1, 0.4], [0.0, 0.0, -1.0]).unwrap();
        assert!((h.t - 0.395).abs() < 1e-9 && h.in_cavity);
        assert!(!p.contains_solid([0.2, 0.1, 0.02]));
        assert!(p.contains_solid([0.2, 0.1, 0.002]));
        assert!(p.contains_solid([0.257, 0.1, 0.02]));
        assert_eq!(p.surface_at(0.2, 0.1), Some((0.005, true)));
    }

    #[test]
    fn slanted_ray_hits_side() {
        let p = Prism {
            fp: Footprint::Rect { cx: 0.0, cy: 0.0, yaw: 0.0, hx: 0.01, hy: 0.01 },
            z0: 0.0,
            z1: 0.1,
            cavity: None,
        };
        let h = p.raycast([-1.0, 0.0, 0.05], [1.0, 0.0, 0.0]).unwrap();
        assert!((h.t - 0.99).abs() < 1e-9);
        assert!((h.normal[0] + 1.0).abs() < 1e-9);
    }
}
