//! Gripper rules: what closing grasps, what opening releases, and where released objects
//! come to rest (stacking, containment, toppling, dropping).
//!
//! Grasp: on close, the object grasped is the graspable object (a block) whose footprint
//! contains the tool tip (x, y) within 1 cm and whose vertical extent contains the tip height
//! (±2 mm), no wider than the 8.5 cm finger opening; failing that, a drawer handle whose
//! footprint contains the tip within 1 cm and whose height range contains it within 1 cm.
//! Anything resting on a grasped block comes along with it. Bowls, boxes, plates, buttons,
//! stains and drawer cabinets are never grasped.
//!
//! Release: the object drops straight down onto the highest surface under its footprint: a
//! block's or plate's top (rests on it), a container's inner floor (inside it: an object whose
//! centre is over the opening and that fits through it slides off the rim into the container,
//! as off a bowl's sloped wall; one too big for the opening rests on the rim), a closed drawer's cabinet top (on it, not in it), an open drawer's
//! tray floor (inside the drawer), or the table. It topples — falls onto the table beside the
//! support — when its centre is not over the support's top or the support's top area is less
//! than 40% of its own footprint. A fall of more than 10 cm is logged as a drop.

use crate::arm::{GRIPPER_OPENING, GripState};
use crate::body::PartKind;
use crate::error::SimError;
use crate::geometry::{Footprint, rot};
use crate::scene::Shape;
use crate::state::EventKind;
use crate::world::{Held, World};

/// Horizontal grasp tolerance around an object's footprint, metres.
pub const GRASP_TOLERANCE: f64 = 0.01;
/// A support smaller than this fraction of the object's footprint makes it topple.
pub const MIN_SUPPORT_AREA: f64 = 0.4;
/// A fall higher than this is a drop, metres.
pub const DROP_HEIGHT: f64 = 0.10;

impl World {
    /// Closes the fingers; grasps what is between them (see module docs).
    pub fn gripper_close(&mut self) -> Result<GripState, SimError> {
        if self.closed {
            return Ok(self.gripper());
        }
        self.closed = true;
        let tip = self.tool.position();
        let mut best: Option<(usize, f64)> = None;
        for (i, b) in self.bodies.iter().enumerate() {
            if !b.category.graspable() {
                continue;
            }
            let narrow = match b.shape {
                Shape::Cuboid { sx, sy, .. } => sx.min(sy),
                Shape::Cylinder { radius, .. } => 2.0 * radius,
            };
            let fp = b.footprint();
            if narrow <= GRIPPER_OPENING
                && fp.contains(tip[0], tip[1], GRASP_TOLERANCE)
                && tip[2] >= b.pos[2] - 0.002
                && tip[2] <= b.top() + 0.002
            {
                let (cx, cy) = fp.centre();
                let d = (cx - tip[0]).hypot(cy - tip[1]);
                if best.is_none_or(|(_, bd)| d < bd) {
                    best = Some((i, d));
                }
            }
        }
        if let Some((i, _)) = best {
            self.grasp_object(i);
            return Ok(self.gripper());
        }
        for (i, b) in self.bodies.iter().enumerate() {
            if let Some(h) = b.handle_prism()
                && h.fp.contains(tip[0], tip[1], GRASP_TOLERANCE)
                && tip[2] >= h.z0 - 0.01
                && tip[2] <= h.z1 + 0.01
            {
                let id = b.id.clone();
                self.held = Held::Handle { drawer: i };
                self.log(EventKind::HandleGrasped { drawer: id });
                self.last_failure = None;
                return Ok(self.gripper());
            }
        }
        self.note_missed_grasp(tip);
        Ok(self.gripper())
    }

    fn note_missed_grasp(&mut self, tip: [f64; 3]) {
        let mut nearest: Option<(usize, f64, bool)> = None;
        for (i, b) in self.bodies.iter().enumerate() {
            let (fp, z0, z1, handle) = if b.category.graspable() {
                (b.footprint(), b.pos[2], b.top(), false)
            } else if let Some(h) = b.handle_prism() {
                (h.fp, h.z0, h.z1, true)
            } else {
                continue;
            };
            let dh = fp.distance(tip[0], tip[1]);
            let dv = if tip[2] > z1 { tip[2] - z1 } else { (z0 - tip[2]).max(0.0) };
            let d = dh.hypot(dv);
            if nearest.is_none_or(|(_, nd, _)| d < nd) {
                nearest = Some((i, d, handle));
            }
        }
        let at = format!("({:.3}, {:.3}, {:.3})", tip[0], tip[1], tip[2]);
        match nearest {
            Some((i, d, handle)) if d <= 0.10 => {
                let what = if handle {
                    format!("the handle of '{}'", self.bodies[i].name)
                } else {
                    format!("'{}'", self.bodies[i].name)
                };
                self.last_failure = Some(format!(
                    "the gripper closed on nothing at {at}; the nearest object, {what}, is {:.1} cm from the grasp point",
                    d * 100.0
                ));
                let id = self.bodies[i].id.clone();
                self.log(EventKind::GraspMissed { nearest: Some(id), distance: Some((d * 1e4).round() / 1e4) });
            }
            _ if tip[2] < 0.15 => {
                self.last_failure =
                    Some(format!("the gripper closed on nothing at {at}; no graspable object is within 10 cm"));
                self.log(EventKind::GraspMissed { nearest: None, distance: None });
            }
            _ => {}
        }
    }

    /// Every body resting (transitively) on body `i`, `i` first.
    pub(crate) fn stack_from(&self, i: usize) -> Vec<usize> {
        let mut out = vec![i];
        let mut k = 0;
        while k < out.len() {
            let cur = out[k];
            for (j, b) in self.bodies.iter().enumerate() {
                if b.rests_on == Some(cur) && !out.contains(&j) {
                    out.push(j);
                }
            }
            k += 1;
        }
        out
    }

    fn grasp_object(&mut self, i: usize) {
        let stack = self.stack_from(i);
        let t = self.tool;
        let members = stack
            .iter()
            .map(|&m| {
                let b = &self.bodies[m];
                (m, [b.pos[0] - t.x, b.pos[1] - t.y, b.pos[2] - t.z], b.yaw)
            })
            .collect();
        for &m in &stack {
            self.bodies[m].inside = None;
        }
        self.bodies[i].rests_on = None;
        let carried = stack[1..].iter().map(|&m| self.bodies[m].id.clone()).collect();
        self.held = Held::Object { body: i, members, tool_yaw: t.yaw };
        let id = self.bodies[i].id.clone();
        self.log(EventKind::Picked { object: id, carried });
        self.last_failure = None;
    }

    /// Opens the fingers; a held object is released and settles (see module docs).
    pub fn gripper_open(&mut self) -> Result<GripState, SimError> {
        let held = std::mem::replace(&mut self.held, Held::Nothing);
        self.closed = false;
        if let Held::Object { body, members, .. } = held {
            let members: Vec<usize> = members.iter().map(|m| m.0).collect();
            self.release(body, &members);
        }
        Ok(self.gripper())
    }

    fn shift(&mut self, members: &[usize], dx: f64, dy: f64, dz: f64) {
        for &m in members {
            let p = &mut self.bodies[m].pos;
            *p = [p[0] + dx, p[1] + dy, p[2] + dz];
        }
    }

    fn support_footprint(&self, body: usize, kind: PartKind) -> Footprint {
        let b = &self.bodies[body];
        match kind {
            PartKind::Main => b.footprint(),
            PartKind::Tray => b.tray_prism().map_or(b.footprint(), |p| p.fp),
            PartKind::Handle => b.handle_prism().map_or(b.footprint(), |p| p.fp),
        }
    }

    /// Drops the released stack onto what is below and records where it came to rest.
    fn release(&mut self, body: usize, members: &[usize]) {
        let bottom = self.bodies[body].pos[2];
        if let Some((dx, dy)) = self.slide_into_opening(&self.bodies[body].footprint(), bottom, members) {
            self.shift(members, dx, dy, 0.0);
        }
        let fp = self.bodies[body].footprint();
        let s = self.support_under(&fp, bottom, members);
        let fall = (bottom - s.z).max(0.0);
        self.shift(members, 0.0, 0.0, s.z - bottom);
        let id = self.bodies[body].id.clone();
        if fall > DROP_HEIGHT {
            self.log(EventKind::Dropped { object: id.clone(), height: (fall * 1e4).round() / 1e4 });
            self.last_failure = Some(format!(
                "'{}' was released {:.1} cm above its support and fell",
                self.bodies[body].name,
                fall * 100.0
            ));
        }
        let topple = match s.part {
            Some((sb, kind)) if !s.in_cavity => {
                let sfp = self.support_footprint(sb, kind);
                let (cx, cy) = fp.centre();
                (!sfp.contains(cx, cy, 0.0) || sfp.area() < MIN_SUPPORT_AREA * fp.area()).then_some((sb, sfp))
            }
            _ => None,
        };
        if let Some((sb, sfp)) = topple {
            self.topple(body, members, sb, &sfp);
            return;
        }
        let (on, inside) = match s.part {
            Some((sb, _)) => (Some(sb), if s.in_cavity { Some(sb) } else { self.bodies[sb].inside }),
            None => (None, None),
        };
        self.bodies[body].rests_on = on;
        for &m in members {
            self.bodies[m].inside = inside;
        }
        let name = |i: Option<usize>| i.map(|i| self.bodies[i].id.clone());
        self.log(EventKind::Placed { object: id, on: name(on), inside: name(inside) });
        if fall <= DROP_HEIGHT {
            self.last_failure = None;
        }
    }

    /// When the released object's centre is over a container's opening and it fits through
    /// the opening, it slides off the rim into the container: the shift that brings its
    /// footprint inside the opening (toward the opening's centre), if any.
    fn slide_into_opening(&self, fp: &Footprint, bottom: f64, members: &[usize]) -> Option<(f64, f64)> {
        let (cx, cy) = fp.centre();
        for part in self.parts(members) {
            let Some((cav, floor)) = part.prism.cavity else {
                continue;
            };
            if !cav.contains(cx, cy, 0.0) || bottom < floor - 0.001 || bottom > part.prism.z1 + 0.002 {
                continue;
            }
            let (ox, oy) = cav.centre();
            for k in 0..=20 {
                let f = k as f64 / 20.0;
                let (dx, dy) = ((ox - cx) * f, (oy - cy) * f);
                if fp.outline().iter().all(|&(x, y)| cav.contains(x + dx, y + dy, -0.0005)) {
                    return Some((dx, dy));
                }
            }
        }
        None
    }

    /// The released object falls over and lands on the table beside its support.
    fn topple(&mut self, body: usize, members: &[usize], support: usize, sfp: &Footprint) {
        let fp = self.bodies[body].footprint();
        let (cx, cy) = fp.centre();
        let (sx, sy) = sfp.centre();
        let (mut dx, mut dy) = (cx - sx, cy - sy);
        let l = dx.hypot(dy);
        if l < 1e-3 {
            // Fall toward the image centre, which keeps it in view.
            let (tx, ty) = (0.20 - sx, -sy);
            let tl = tx.hypot(ty);
            (dx, dy) = if tl > 1e-3 { (tx / tl, ty / tl) } else { (-1.0, 0.0) };
        } else {
            (dx, dy) = (dx / l, dy / l);
        }
        let d = sfp.radius() + fp.radius() + 0.005;
        let (nx, ny) = (sx + dx * d, sy + dy * d);
        self.shift(members, nx - cx, ny - cy, 0.0);
        for &m in members {
            // Lying on its side: a quarter turn of yaw stands in for the new orientation.
            let b = &mut self.bodies[m];
            b.yaw += 0.6;
            let (ox, oy) = rot(b.pos[0] - nx, b.pos[1] - ny, 0.6);
            b.pos[0] = nx + ox;
            b.pos[1] = ny + oy;
        }
        self.bodies[body].toppled = true;
        let from = self.bodies[support].id.clone();
        let id = self.bodies[body].id.clone();
        self.log(EventKind::Toppled { object: id.clone(), from: Some(from.clone()) });
        // Settle the whole stack at the new place, bottom first.
        for (k, &m) in members.iter().enumerate() {
            let fpm = self.bodies[m].footprint();
            let s = self.support_under(&fpm, f64::INFINITY, &members[k..]);
            self.bodies[m].pos[2] = s.z;
            let (on, inside) = match s.part {
                Some((sb, _)) => (Some(sb), if s.in_cavity { Some(sb) } else { self.bodies[sb].inside }),
                None => (None, None),
            };
            self.bodies[m].rests_on = on;
            self.bodies[m].inside = inside;
        }
        let on = self.bodies[body].rests_on.map(|i| self.bodies[i].id.clone());
        let inside = self.bodies[body].inside.map(|i| self.bodies[i].id.clone());
        self.log(EventKind::Placed { object: id, on, inside });
        self.last_failure = Some(format!(
            "'{}' toppled off '{}' and fell beside it: {}",
            self.bodies[body].name,
            self.bodies[support].name,
            if sfp.area() < MIN_SUPPORT_AREA * fp.area() {
                "the support's top is much smaller than the object"
            } else {
                "its centre was not over the support"
            }
        ));
    }
}
