//! The mobile base: sites (a table in a room, at a map position), driving between them, moving
//! along a table, people who can be identified by face and followed.
//!
//! Bodies stay in the robot frame (origin at the arm base). The base's map position is
//! [`World::base`]; when the base drives by `d`, every body not in the gripper shifts by `-d`,
//! so the arm, camera and every physical rule work unchanged at any site. Sites are at least
//! 3 m apart, beyond the camera and the arm, so only the current site's table is seen or
//! touched. The base drives only with the arm at home and no drawer handle in the fingers.

use serde::{Deserialize, Serialize};

use crate::arm::HOME;
use crate::error::SimError;
use crate::scene::Category;
use crate::state::EventKind;
use crate::world::{Held, World};

/// Drive speed of the base, metres per second (for the motion clock).
pub const BASE_SPEED: f64 = 0.5;
/// Walking speed of a followed person, metres per second.
pub const WALK_SPEED: f64 = 0.8;
/// How far from a site's docking position the base still counts as at that site, metres.
pub const AT_SITE_RADIUS: f64 = 1.0;
/// Where `approach` brings its target: the arm's working point in front of the base.
pub const WORKING_POINT: [f64; 2] = [0.30, 0.0];
/// How far the base may back off (negative) or come closer (positive) from its docking
/// position along x before the table is in the way, metres.
pub const APPROACH_X: [f64; 2] = [-0.20, 0.10];
/// How far the base may drive along the table either side of its docking position, metres.
pub const APPROACH_Y: f64 = 0.60;
/// How close to a person's outline a `follow` target must be, metres.
const PERSON_TOLERANCE: f64 = 0.03;

/// A site as the base reports it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SiteInfo {
    /// Name navigation takes.
    pub name: String,
    /// Room it is in.
    pub room: String,
    /// Free text.
    pub description: String,
}

/// One face the face detector sees: the person's identity and their detection box.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Face {
    /// Face id ("alice").
    pub id: String,
    /// Confidence in [0.5, 1.0].
    pub score: f64,
    /// The person's box in pixels, as detection of "person" gives it.
    pub bbox: [f64; 4],
}

impl World {
    /// Whether this world has a mobile base (its scene has sites).
    pub fn is_mobile(&self) -> bool {
        !self.sites.is_empty()
    }

    /// Every site, in scene order.
    pub fn sites(&self) -> Vec<SiteInfo> {
        self.sites
            .iter()
            .map(|s| SiteInfo { name: s.name.clone(), room: s.room.clone(), description: s.description.clone() })
            .collect()
    }

    /// The site the base is at (within [`AT_SITE_RADIUS`] of its docking position).
    pub fn current_site(&self) -> Option<String> {
        self.current_site_index().map(|i| self.sites[i].name.clone())
    }

    /// Index of the site whose table a robot-frame point `p` (x, y) belongs to.
    pub(crate) fn site_near(&self, p: [f64; 2]) -> Option<usize> {
        let map = [p[0] + self.base[0], p[1] + self.base[1]];
        self.sites
            .iter()
            .enumerate()
            .map(|(i, s)| (i, (s.x - map[0]).hypot(s.y - map[1])))
            .filter(|&(_, d)| d <= 2.0 * AT_SITE_RADIUS)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
    }

    fn no_base(&self) -> Result<(), SimError> {
        if self.is_mobile() {
            Ok(())
        } else {
            Err(SimError::InvalidArgument(format!(
                "scene '{}' has no sites: this robot is a fixed arm without a mobile base",
                self.scene_name
            )))
        }
    }

    /// The base may drive only with the arm folded at home and no drawer handle held.
    fn ready_to_drive(&self) -> Result<(), SimError> {
        self.no_base()?;
        if matches!(self.held, Held::Handle { .. }) {
            return Err(SimError::InvalidArgument(
                "the gripper holds a drawer handle; release it before the base drives".into(),
            ));
        }
        let t = self.tool;
        let off = (t.x - HOME.x).abs().max((t.y - HOME.y).abs()).max((t.z - HOME.z).abs());
        if off > 0.005 {
            return Err(SimError::InvalidArgument(format!(
                "the arm is at ({:.3}, {:.3}, {:.3}), not at home; the base drives only with the arm at home",
                t.x, t.y, t.z
            )));
        }
        Ok(())
    }

    /// Move the base to map position `to`: every body not in the gripper shifts the other way.
    fn drive_to(&mut self, to: [f64; 2]) {
        let d = [to[0] - self.base[0], to[1] - self.base[1]];
        let held = self.held_members();
        for (i, b) in self.bodies.iter_mut().enumerate() {
            if !held.contains(&i) {
                b.pos[0] -= d[0];
                b.pos[1] -= d[1];
            }
        }
        self.base = to;
        self.time_s += d[0].hypot(d[1]) / BASE_SPEED;
    }

    fn site_index(&self, name: &str) -> Result<usize, SimError> {
        self.sites.iter().position(|s| s.name == name).ok_or_else(|| {
            let names: Vec<&str> = self.sites.iter().map(|s| s.name.as_str()).collect();
            SimError::InvalidArgument(format!("there is no site '{name}'; the sites are: {}", names.join(", ")))
        })
    }

    /// Drive to site `name` and dock there, facing its table.
    pub fn navigate(&mut self, name: &str) -> Result<(), SimError> {
        self.no_base()?;
        let k = self.site_index(name)?;
        self.ready_to_drive()?;
        let from = self.current_site();
        self.drive_to([self.sites[k].x, self.sites[k].y]);
        self.log(EventKind::Navigated { from, to: name.to_string() });
        Ok(())
    }

    /// Drive beside the current table so that robot-frame point `target` comes to the
    /// [`WORKING_POINT`]; refused when that would take the base off its side of the table.
    pub fn approach(&mut self, target: [f64; 3]) -> Result<(), SimError> {
        self.ready_to_drive()?;
        if target.iter().any(|v| !v.is_finite()) {
            return Err(SimError::NotFinite(format!("target {target:?} is not finite")));
        }
        let Some(k) = self.current_site_index() else {
            return Err(SimError::InvalidArgument("the base is not at a site; navigate to one first".into()));
        };
        let site = [self.sites[k].x, self.sites[k].y];
        let to = [self.base[0] + target[0] - WORKING_POINT[0], self.base[1] + target[1] - WORKING_POINT[1]];
        let (dx, dy) = (to[0] - site[0], to[1] - site[1]);
        if !(APPROACH_X[0]..=APPROACH_X[1]).contains(&dx) || dy.abs() > APPROACH_Y {
            return Err(SimError::Unreachable(format!(
                "the base cannot bring ({:.3}, {:.3}) to its arm: that needs it {dx:+.2} m forward and {dy:+.2} m \
                 sideways from where it docks at '{}', beyond {:+.2}..{:+.2} m forward and ±{APPROACH_Y:.2} m along \
                 the table",
                target[0], target[1], self.sites[k].name, APPROACH_X[0], APPROACH_X[1]
            )));
        }
        self.drive_to(to);
        self.log(EventKind::Approached { site: self.sites[k].name.clone(), offset: [round(dx), round(dy)] });
        Ok(())
    }

    fn current_site_index(&self) -> Option<usize> {
        self.site_near([0.0, 0.0])
    }

    /// Lock on the person standing at robot-frame point `target` and follow them to where they
    /// go (their `walks_to` site, the same spot at its table); the base docks there. Returns
    /// that site's name. Anything handed to the person goes with them.
    pub fn follow(&mut self, target: [f64; 3]) -> Result<String, SimError> {
        self.ready_to_drive()?;
        if target.iter().any(|v| !v.is_finite()) {
            return Err(SimError::NotFinite(format!("target {target:?} is not finite")));
        }
        let held = self.held_members();
        let person = self
            .bodies
            .iter()
            .enumerate()
            .filter(|(i, b)| b.category == Category::Person && !held.contains(i))
            .find(|(_, b)| b.footprint().contains(target[0], target[1], PERSON_TOLERANCE))
            .map(|(i, _)| i)
            .ok_or_else(|| {
                SimError::InvalidArgument(format!(
                    "there is no person at ({:.3}, {:.3}); give the box of a person",
                    target[0], target[1]
                ))
            })?;
        let id = self.bodies[person].id.clone();
        let Some(dest) = self.bodies[person].walks_to else {
            return Err(SimError::InvalidArgument(format!("{id} is staying here; there is nowhere to follow them")));
        };
        let here = self.site_near([self.bodies[person].pos[0], self.bodies[person].pos[1]]).unwrap_or(dest);
        let d = [self.sites[dest].x - self.sites[here].x, self.sites[dest].y - self.sites[here].y];
        let group = self.resting_group(person);
        for &m in &group {
            self.bodies[m].pos[0] += d[0];
            self.bodies[m].pos[1] += d[1];
        }
        if let Some((m, j)) = group.iter().find_map(|&m| self.overlapping_other(m, &group).map(|j| (m, j))) {
            for &m in &group {
                self.bodies[m].pos[0] -= d[0];
                self.bodies[m].pos[1] -= d[1];
            }
            return Err(SimError::Collision(format!(
                "{id} cannot get to '{}': '{}' would stand in '{}'",
                self.sites[dest].name, self.bodies[m].id, self.bodies[j].id
            )));
        }
        self.time_s += d[0].hypot(d[1]) / WALK_SPEED;
        self.bodies[person].walks_to = None;
        let to = self.sites[dest].name.clone();
        let dock = [self.sites[dest].x, self.sites[dest].y];
        self.drive_to(dock);
        self.log(EventKind::Followed { person: id, to: to.clone() });
        Ok(to)
    }

    /// Body `root` and everything resting on it, transitively.
    fn resting_group(&self, root: usize) -> Vec<usize> {
        let mut group = vec![root];
        let mut i = 0;
        while i < group.len() {
            let g = group[i];
            let on: Vec<usize> =
                (0..self.bodies.len()).filter(|&j| self.bodies[j].rests_on == Some(g) && !group.contains(&j)).collect();
            group.extend(on);
            i += 1;
        }
        group
    }

    /// The faces the camera sees now: every visible person with their face id. Noise-free
    /// (the face detector is treated as reliable; detection noise applies to `detect`).
    pub fn faces(&self) -> Vec<Face> {
        self.detect_exact("person")
            .into_iter()
            .filter_map(|(i, d)| {
                let id = self.bodies[i].face_id.clone()?;
                Some(Face { id, score: d.score, bbox: d.bbox })
            })
            .collect()
    }
}

fn round(v: f64) -> f64 {
    (v * 1e4).round() / 1e4
}
