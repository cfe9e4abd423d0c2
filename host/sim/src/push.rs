//! Pushing: a horizontal move of the closed, empty gripper that meets a free-standing block
//! slides the block along the move instead of stopping.
//!
//! Rule: the block must rest on the table (not on or in anything) with nothing on it. The
//! rest of the move after contact is the push: the block's footprint is swept along it in
//! 2 mm steps, and the whole push is refused — block unmoved, arm stopped at the contact
//! point, the move returning `Err(Collision)` with the reason — when any step would put part
//! of the block off the table top or into another object. Otherwise the block ends displaced
//! by the remaining distance and the tool at the move's target.

use crate::arm::Pose;
use crate::error::SimError;
use crate::geometry::Footprint;
use crate::scene::Category;
use crate::state::EventKind;
use crate::world::{Held, World};

/// The table top's extent in x, metres (robot frame; the base is at x = 0).
pub const TABLE_X: [f64; 2] = [0.0, 0.60];
/// The table top's extent in y, metres.
pub const TABLE_Y: [f64; 2] = [-0.30, 0.30];
/// Sweep step of a push, metres.
const STEP: f64 = 0.002;

/// What a contact during a move turned into.
pub(crate) enum Contact {
    /// Not a push: the ordinary collision rule applies.
    NotAPush,
    /// The block was pushed and the tool reached the target.
    Pushed,
    /// A push the world refuses; the message says why.
    Refused(String),
}

fn translated(fp: Footprint, dx: f64, dy: f64) -> Footprint {
    match fp {
        Footprint::Rect { cx, cy, yaw, hx, hy } => Footprint::Rect { cx: cx + dx, cy: cy + dy, yaw, hx, hy },
        Footprint::Circle { cx, cy, r } => Footprint::Circle { cx: cx + dx, cy: cy + dy, r },
    }
}

fn on_table(fp: &Footprint) -> bool {
    fp.outline().iter().all(|&(x, y)| (TABLE_X[0]..=TABLE_X[1]).contains(&x) && (TABLE_Y[0]..=TABLE_Y[1]).contains(&y))
}

fn overlap(a: &Footprint, b: &Footprint) -> bool {
    a.samples(5, 0.001).iter().any(|&(x, y)| b.contains(x, y, 0.0))
        || b.samples(5, 0.001).iter().any(|&(x, y)| a.contains(x, y, 0.0))
}

impl World {
    /// The tool, moving from `start` to `target`, touched body `with` at `contact`: push it if
    /// the rule allows (see the module docs).
    pub(crate) fn try_push(&mut self, start: &Pose, contact: Pose, target: &Pose, with: &str) -> Contact {
        let horizontal = (target.z - start.z).abs() < 0.002;
        if !self.closed || self.held != Held::Nothing || !horizontal {
            return Contact::NotAPush;
        }
        let Some(i) = self.bodies.iter().position(|b| b.id == with) else { return Contact::NotAPush };
        let b = &self.bodies[i];
        if b.category != Category::Block {
            return Contact::NotAPush;
        }
        let name = b.name.clone();
        if b.rests_on.is_some() || b.inside.is_some() {
            return Contact::Refused(format!(
                "'{name}' is not standing on the table; only a block on the table slides"
            ));
        }
        if let Some(on_top) = self.bodies.iter().find(|o| o.rests_on == Some(i)) {
            return Contact::Refused(format!("'{}' rests on '{name}'; pushing would topple it", on_top.name));
        }
        let (dx, dy) = (target.x - contact.x, target.y - contact.y);
        let distance = dx.hypot(dy);
        let (ux, uy) = (dx / distance.max(1e-12), dy / distance.max(1e-12));
        let footprint = b.footprint();
        let (top, bottom) = (b.top(), b.pos[2]);
        let steps = ((distance / STEP).ceil() as usize).max(1);
        for k in 1..=steps {
            let s = distance * k as f64 / steps as f64;
            let moved = translated(footprint, ux * s, uy * s);
            if !on_table(&moved) {
                return Contact::Refused(format!(
                    "pushing '{name}' {:.1} cm further would put it over the table's edge",
                    distance * 100.0
                ));
            }
            let blocker = self.bodies.iter().enumerate().find(|&(j, o)| {
                j != i
                    && o.category != Category::Stain
                    && o.pos[2] < top - 0.002
                    && bottom < o.top() - 0.002
                    && overlap(&moved, &o.footprint())
            });
            if let Some((_, o)) = blocker {
                return Contact::Refused(format!(
                    "pushing '{name}' would drive it into '{}' after {:.1} cm",
                    o.name,
                    s * 100.0
                ));
            }
        }
        let from = [self.bodies[i].pos[0], self.bodies[i].pos[1]];
        self.bodies[i].pos[0] += ux * distance;
        self.bodies[i].pos[1] += uy * distance;
        let to = [self.bodies[i].pos[0], self.bodies[i].pos[1]];
        self.set_tool(*target);
        self.log(EventKind::Pushed { object: with.to_string(), from, to });
        Contact::Pushed
    }

    /// The error a refused push returns, after stopping the arm at `contact`.
    pub(crate) fn refuse_push(&mut self, contact: Pose, with: String, reason: String) -> SimError {
        self.set_tool(contact);
        self.log(EventKind::Collision { with, at: contact.position() });
        let msg = format!("the push was refused: {reason}; the arm stopped at the contact point");
        self.last_failure = Some(msg.clone());
        SimError::Collision(msg)
    }
}
