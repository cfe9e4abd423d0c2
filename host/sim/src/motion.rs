//! Arm motion: linear moves with contact detection, drawer sliding, button presses, wiping.
//!
//! Contact rule: a move is simulated in 2 mm steps. The tool tip may not enter solid material
//! and the held object's bottom may not sink into a surface under it. On contact the arm
//! stops at the contact point. A straight-down move (less than 2 mm sideways) is a guarded
//! descent: stopping on contact is its normal end and it returns Ok (the skills rely on this
//! for placing tall objects and for picks that meet a surface). Any other move that makes
//! contact returns `Err(Collision)` with the arm left at the contact point.
//!
//! What the tool tip passes through: open containers' insides, stains (flat), a button cap's
//! first 8 mm, the held object, and — while the fingers are open — graspable objects and
//! drawer handles (open fingers straddle them). A sideways move of the closed, empty gripper
//! into a block standing on the table pushes it ([`crate::push`]).

use crate::arm::{HOME, MAX_SPEED, Pose, validate_move};
use crate::body::{BUTTON_TRAVEL, PartKind};
use crate::error::SimError;
use crate::geometry::{Footprint, rot};
use crate::push::Contact;
use crate::scene::Category;
use crate::state::EventKind;
use crate::world::{Held, World};

/// Simulation step along a move, metres.
const STEP: f64 = 0.002;
/// Half width of the tool's wiping contact, metres.
pub const WIPE_HALF_WIDTH: f64 = 0.01;
/// How far above a stain's surface the tool still wipes, metres.
pub const WIPE_CONTACT: f64 = 0.01;
/// Fraction of a stain that must be wiped for it to count as clean.
pub const CLEAN_FRACTION: f64 = 0.7;

fn lerp(a: &Pose, b: &Pose, f: f64) -> Pose {
    Pose {
        x: a.x + (b.x - a.x) * f,
        y: a.y + (b.y - a.y) * f,
        z: a.z + (b.z - a.z) * f,
        roll: a.roll + (b.roll - a.roll) * f,
        pitch: a.pitch + (b.pitch - a.pitch) * f,
        yaw: a.yaw + (b.yaw - a.yaw) * f,
    }
}

fn dist(a: &Pose, b: &Pose) -> f64 {
    ((b.x - a.x).powi(2) + (b.y - a.y).powi(2) + (b.z - a.z).powi(2)).sqrt()
}

impl World {
    /// Moves the tool tip in a straight line to `target` at `speed` (m/s). Refused (arm does
    /// not move) outside the workspace, below the table or above 0.25 m/s; stops early on
    /// contact (see the module docs).
    pub fn move_linear(&mut self, target: Pose, speed: f64) -> Result<(), SimError> {
        if let Err(e) = validate_move(&target, speed) {
            self.last_failure = Some(format!("the arm refused a move: {e}"));
            return Err(e);
        }
        if let Held::Handle { drawer } = self.held {
            return self.drive_drawer(drawer, target, speed);
        }
        let start = self.tool;
        let total = dist(&start, &target);
        let steps = ((total / STEP).ceil() as usize).max(1);
        let base = self.penetration(&start).0;
        let guarded = (target.x - start.x).hypot(target.y - start.y) < 0.002 && target.z < start.z;
        let mut prev = start;
        for i in 1..=steps {
            let p = lerp(&start, &target, i as f64 / steps as f64);
            let (depth, with) = self.penetration(&p);
            if depth > base + 0.001 {
                let (mut lo, mut hi) = (0.0, 1.0);
                for _ in 0..20 {
                    let mid = (lo + hi) / 2.0;
                    if self.penetration(&lerp(&prev, &p, mid)).0 > base + 1e-4 { hi = mid } else { lo = mid }
                }
                let contact = lerp(&prev, &p, lo);
                self.wipe_segment(&prev, &contact);
                match self.try_push(&start, contact, &target, &with) {
                    Contact::Pushed => {
                        self.time_s += total / speed;
                        return Ok(());
                    }
                    Contact::Refused(reason) => {
                        self.time_s += dist(&start, &contact) / speed;
                        return Err(self.refuse_push(contact, with, reason));
                    }
                    Contact::NotAPush => {}
                }
                self.set_tool(contact);
                self.time_s += dist(&start, &contact) / speed;
                if guarded {
                    self.after_descent(&start);
                    return Ok(());
                }
                let at = contact.position();
                let msg = format!(
                    "the move to ({:.3}, {:.3}, {:.3}) stopped at ({:.3}, {:.3}, {:.3}): {} hit '{with}'",
                    target.x,
                    target.y,
                    target.z,
                    at[0],
                    at[1],
                    at[2],
                    match &self.held {
                        Held::Object { body, .. } => format!("the held '{}'", self.bodies[*body].name),
                        _ => "the tool".to_string(),
                    }
                );
                self.log(EventKind::Collision { with, at });
                self.last_failure = Some(msg.clone());
                return Err(SimError::Collision(msg));
            }
            self.wipe_segment(&prev, &p);
            self.set_tool(p);
            prev = p;
        }
        self.time_s += total / speed;
        if target.z < start.z - 0.001 {
            self.after_descent(&start);
        }
        Ok(())
    }

    /// Returns the tool to the home pose (a linear move at full speed).
    pub fn home(&mut self) -> Result<(), SimError> {
        self.move_linear(HOME, MAX_SPEED)
    }

    /// Puts the tool at `p`, carrying the held stack.
    pub(crate) fn set_tool(&mut self, p: Pose) {
        self.tool = p;
        if let Held::Object { members, tool_yaw, .. } = &self.held {
            let dyaw = p.yaw - tool_yaw;
            for &(m, off, yaw0) in members {
                let (ox, oy) = rot(off[0], off[1], dyaw);
                self.bodies[m].pos = [p.x + ox, p.y + oy, p.z + off[2]];
                self.bodies[m].yaw = yaw0 + dyaw;
            }
        }
    }

    /// Deepest interpenetration (metres) if the tool were at `p`, and with what.
    fn penetration(&self, p: &Pose) -> (f64, String) {
        let held = self.held_members();
        let parts = self.parts(&[]);
        let mut worst = (0.0, String::new());
        let tip = p.position();
        for part in &parts {
            let b = &self.bodies[part.body];
            let straddled = !self.closed && (b.category.graspable() || part.kind == PartKind::Handle);
            if b.category == Category::Stain || straddled {
                continue;
            }
            let mut prism = part.prism;
            if b.category == Category::Button {
                prism.z1 -= BUTTON_TRAVEL;
            }
            if prism.contains_solid(tip)
                && let Some((s, _)) = prism.surface_at(tip[0], tip[1])
            {
                let d = s.min(prism.z1) - tip[2];
                if d > worst.0 {
                    worst = (d, b.id.clone());
                }
            }
        }
        if let Held::Object { members, tool_yaw, .. } = &self.held {
            let dyaw = p.yaw - tool_yaw;
            for &(m, off, yaw0) in members {
                let mb = &self.bodies[m];
                let (ox, oy) = rot(off[0], off[1], dyaw);
                let bottom = p.z + off[2];
                let top = bottom + mb.shape.height();
                let fp = match mb.footprint() {
                    Footprint::Rect { hx, hy, .. } => {
                        Footprint::Rect { cx: p.x + ox, cy: p.y + oy, yaw: yaw0 + dyaw, hx, hy }
                    }
                    Footprint::Circle { r, .. } => Footprint::Circle { cx: p.x + ox, cy: p.y + oy, r },
                };
                if bottom < -1e-4 && -bottom > worst.0 {
                    worst = (-bottom, "table".into());
                }
                for (x, y) in fp.samples(4, 0.002) {
                    for part in &parts {
                        let b = &self.bodies[part.body];
                        if b.category == Category::Stain || held.contains(&part.body) || part.prism.z0 >= top {
                            continue;
                        }
                        if let Some((s, _)) = part.prism.surface_at(x, y)
                            && s - bottom > worst.0
                        {
                            worst = (s - bottom, b.id.clone());
                        }
                    }
                }
            }
        }
        worst
    }

    /// Effects at the end of a downward move: button presses.
    fn after_descent(&mut self, start: &Pose) {
        let tip = self.tool.position();
        for i in 0..self.bodies.len() {
            let b = &self.bodies[i];
            if b.category != Category::Button {
                continue;
            }
            let top = b.top();
            let fp = b.footprint();
            let inside = fp.contains(tip[0], tip[1], 0.002);
            if inside && start.z > top && tip[2] <= top - 0.003 && tip[2] >= top - 0.03 {
                let pressed = !b.pressed;
                let id = b.id.clone();
                self.bodies[i].pressed = pressed;
                self.log(EventKind::ButtonToggled { button: id, pressed });
                self.last_failure = None;
            } else if fp.distance(tip[0], tip[1]) < 0.03 && tip[2] < top + 0.01 {
                self.last_failure = Some(if inside {
                    format!(
                        "the tool pressed '{}' only {:.1} mm deep; a press needs at least 3 mm",
                        b.name,
                        ((top - tip[2]) * 1000.0).max(0.0)
                    )
                } else {
                    format!(
                        "the tool came down {:.1} cm beside '{}' and did not press it",
                        fp.distance(tip[0], tip[1]) * 100.0,
                        b.name
                    )
                });
            }
        }
    }

    /// Marks stain cells swept by the segment a-b when it runs at contact height.
    fn wipe_segment(&mut self, a: &Pose, b: &Pose) {
        for i in 0..self.bodies.len() {
            let body = &self.bodies[i];
            if body.stain.is_none() {
                continue;
            }
            let top = body.top();
            let low = |z: f64| z >= top - 0.002 && z <= top + WIPE_CONTACT;
            if !low(a.z) || !low(b.z) {
                continue;
            }
            let cells = body.stain_cells();
            let (dx, dy) = (b.x - a.x, b.y - a.y);
            let len2 = dx * dx + dy * dy;
            let name = body.id.clone();
            let Some(s) = self.bodies[i].stain.as_mut() else {
                continue;
            };
            for (k, (cx, cy)) in cells.into_iter().enumerate() {
                let t = if len2 > 0.0 { (((cx - a.x) * dx + (cy - a.y) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
                let (px, py) = (a.x + t * dx, a.y + t * dy);
                if (cx - px).hypot(cy - py) <= WIPE_HALF_WIDTH {
                    s.wiped[k] = true;
                }
            }
            if !s.clean && s.fraction() >= CLEAN_FRACTION {
                s.clean = true;
                self.log(EventKind::StainCleaned { stain: name });
                self.last_failure = None;
            }
        }
    }

    /// A move while the fingers hold a drawer handle: motion along the drawer's axis slides
    /// the drawer (clamped to its travel; the arm stops at the end stop); a move that goes
    /// mostly across the axis (or up/down) makes the handle slip out of the fingers.
    fn drive_drawer(&mut self, di: usize, target: Pose, speed: f64) -> Result<(), SimError> {
        let start = self.tool;
        let (ax, ay) = self.bodies[di].drawer_axis();
        let (dx, dy, dz) = (target.x - start.x, target.y - start.y, target.z - start.z);
        let along = dx * ax + dy * ay;
        let perp = ((dx - along * ax).powi(2) + (dy - along * ay).powi(2) + dz * dz).sqrt();
        if perp > 0.005 + 0.3 * along.abs() {
            let id = self.bodies[di].id.clone();
            self.held = Held::Nothing;
            self.log(EventKind::HandleSlipped { drawer: id });
            self.last_failure = Some(format!(
                "the handle of '{}' slipped out of the gripper: the move went across the drawer's sliding direction",
                self.bodies[di].name
            ));
            return self.move_linear(target, speed);
        }
        let Some(m) = self.bodies[di].drawer else {
            return Ok(());
        };
        let from = m.ext;
        let want = (m.ext + along).clamp(0.0, m.travel);
        let (to, blocker) = self.drawer_reach(di, from, want);
        let moved = to - from;
        self.bodies[di].drawer = Some(crate::body::DrawerMech { ext: to, ..m });
        for b in self.bodies.iter_mut() {
            if b.inside == Some(di) {
                b.pos[0] += moved * ax;
                b.pos[1] += moved * ay;
            }
        }
        let end = Pose { x: start.x + moved * ax, y: start.y + moved * ay, ..target };
        let end = Pose { z: start.z, ..end };
        self.time_s += dist(&start, &end) / speed;
        self.tool = end;
        let id = self.bodies[di].id.clone();
        if moved.abs() > 1e-4 {
            self.log(EventKind::DrawerMoved { drawer: id.clone(), from, to });
        }
        if from < 0.8 * m.travel - 1e-9 && to >= 0.8 * m.travel - 1e-9 {
            self.log(EventKind::DrawerOpened { drawer: id.clone() });
            self.last_failure = None;
        }
        if from > 0.1 * m.travel + 1e-9 && to <= 0.1 * m.travel + 1e-9 {
            self.log(EventKind::DrawerClosed { drawer: id.clone() });
            self.last_failure = None;
        }
        if let Some(with) = blocker {
            let msg =
                format!("the drawer '{}' ran into '{with}' and stopped at {:.1} cm", self.bodies[di].name, to * 100.0);
            self.log(EventKind::Collision { with, at: end.position() });
            self.last_failure = Some(msg.clone());
            return Err(SimError::Collision(msg));
        }
        Ok(())
    }

    /// How far the drawer can slide from `from` toward `want` before its tray or handle runs
    /// into another object; returns the reachable extension and the blocker.
    fn drawer_reach(&mut self, di: usize, from: f64, want: f64) -> (f64, Option<String>) {
        if want <= from {
            return (want, None);
        }
        let m = self.bodies[di].drawer.expect("drawer");
        let mut ext = from;
        let n = (((want - from) / STEP).ceil() as usize).max(1);
        for k in 1..=n {
            let e = from + (want - from) * k as f64 / n as f64;
            self.bodies[di].drawer = Some(crate::body::DrawerMech { ext: e, ..m });
            let prisms: Vec<_> =
                [self.bodies[di].tray_prism(), self.bodies[di].handle_prism()].into_iter().flatten().collect();
            let held = self.held_members();
            let blocker = self.bodies.iter().enumerate().find(|(j, b)| {
                *j != di
                    && b.inside != Some(di)
                    && b.category != Category::Stain
                    && !held.contains(j)
                    && prisms.iter().any(|p| {
                        b.pos[2] < p.z1 - 0.001
                            && b.top() > p.z0 + 0.001
                            && b.footprint().samples(5, 0.001).iter().any(|&(x, y)| p.fp.contains(x, y, 0.0))
                    })
            });
            if let Some((_, b)) = blocker {
                let id = b.id.clone();
                self.bodies[di].drawer = Some(m);
                return (ext, Some(id));
            }
            ext = e;
        }
        self.bodies[di].drawer = Some(m);
        (ext, None)
    }
}
