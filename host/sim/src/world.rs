//! The [`World`]: scene construction (placement, settling, seeded jitter), shared queries
//! (parts, ray casting, support search) and the state snapshot.

use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};

use crate::arm::{GripState, HOME, Pose};
use crate::body::{Body, CABINET_WALL, DrawerMech, Part, PartKind};
use crate::camera::CameraInfo;
use crate::error::SimError;
use crate::geometry::{Footprint, V3};
use crate::scene::{Category, ObjectSpec, Scene, SiteSpec, parse_color};
use crate::state::{DrawerState, Event, EventKind, ObjectState, SceneState};

/// Salt separating the perception noise stream from the placement stream of one seed.
const PERCEPTION_SALT: u64 = 0x5EED_0F9E_3779_B97F;

/// What the gripper holds.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Held {
    /// Nothing.
    Nothing,
    /// An object and everything stacked on it; offsets are from the tool tip at grasp time.
    Object {
        /// The grasped body.
        body: usize,
        /// Every carried body (grasped one first): index, position offset, yaw at grasp.
        members: Vec<(usize, V3, f64)>,
        /// Tool yaw at grasp time.
        tool_yaw: f64,
    },
    /// A drawer handle.
    Handle {
        /// The drawer body.
        drawer: usize,
    },
}

/// The highest surface found under a footprint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Support {
    /// Height of the surface.
    pub z: f64,
    /// Supporting body and part; `None` = the table.
    pub part: Option<(usize, PartKind)>,
    /// Whether the surface is a container's inner floor.
    pub in_cavity: bool,
}

/// The simulated world behind the perception and arm capabilities: scene, arm, gripper,
/// camera and a seeded random stream for perception noise. Deterministic given scene, seed
/// and the sequence of calls.
pub struct World {
    pub(crate) scene_name: String,
    pub(crate) seed: u64,
    pub(crate) bodies: Vec<Body>,
    pub(crate) tool: Pose,
    pub(crate) closed: bool,
    pub(crate) held: Held,
    pub(crate) rng: ChaCha8Rng,
    pub(crate) events: Vec<Event>,
    pub(crate) time_s: f64,
    pub(crate) last_failure: Option<String>,
    /// Mobile scenes: the sites (empty for a fixed arm).
    pub(crate) sites: Vec<SiteSpec>,
    /// Map position of the base (the robot frame's origin); bodies are stored in the robot
    /// frame, so when the base drives every body not in the gripper shifts the other way.
    pub(crate) base: [f64; 2],
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World").field("scene", &self.scene_name).field("seed", &self.seed).finish_non_exhaustive()
    }
}

fn jitter_amplitude(c: Category) -> (f64, f64) {
    match c {
        Category::Block => (0.008, 0.15),
        Category::Bowl | Category::Box | Category::Plate => (0.005, 0.05),
        Category::Drawer => (0.003, 0.02),
        Category::Button => (0.004, 0.0),
        Category::Stain => (0.005, 0.10),
        Category::Person => (0.005, 0.0),
    }
}

impl World {
    /// Builds the world from a scene. Seed 0 places everything exactly as the file says and
    /// perceives without noise; any other seed jitters placement (up to ~1 cm, some yaw) and
    /// makes perception noisy (box jitter, ~10% missed detections, ~5% false positives).
    pub fn new(scene: &Scene, seed: u64) -> Result<World, SimError> {
        scene.validate()?;
        let mut w = World {
            scene_name: scene.name.clone(),
            seed,
            bodies: Vec::with_capacity(scene.objects.len()),
            tool: HOME,
            closed: false,
            held: Held::Nothing,
            rng: ChaCha8Rng::seed_from_u64(seed ^ PERCEPTION_SALT),
            events: Vec::new(),
            time_s: 0.0,
            last_failure: None,
            sites: scene.sites.clone(),
            base: [0.0, 0.0],
        };
        if let Some(start) = scene.sites.get(scene.start_index()) {
            w.base = [start.x, start.y];
        }
        for spec in &scene.objects {
            let [dx, dy] = w.site_offset(spec.site.as_deref());
            w.place(spec, spec.x + dx, spec.y + dy, spec.yaw, true)?;
        }
        if seed != 0 {
            let base = std::mem::take(&mut w.bodies);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut disp: Vec<(f64, f64)> = Vec::with_capacity(base.len());
            for (i, spec) in scene.objects.iter().enumerate() {
                let b = &base[i];
                let parent = b.inside.or(b.rests_on);
                let (pdx, pdy) = parent.map_or((0.0, 0.0), |p| disp[p]);
                let (amp, yaw_amp) = jitter_amplitude(spec.category);
                let amp = if parent.is_some() { amp.min(0.003) } else { amp };
                let mut accepted = None;
                for _ in 0..10 {
                    let dx = rng.random_range(-amp..=amp);
                    let dy = rng.random_range(-amp..=amp);
                    let dyaw = if yaw_amp > 0.0 { rng.random_range(-yaw_amp..=yaw_amp) } else { 0.0 };
                    let (x, y) = (b.pos[0] + pdx + dx, b.pos[1] + pdy + dy);
                    if w.place(spec, x, y, b.yaw + dyaw, false).is_ok()
                        && w.bodies[i].rests_on == b.rests_on
                        && w.bodies[i].inside == b.inside
                        && w.overlaps_any(i).is_none()
                    {
                        accepted = Some((pdx + dx, pdy + dy));
                        break;
                    }
                    w.bodies.truncate(i);
                }
                let d = match accepted {
                    Some(d) => d,
                    None => {
                        w.place(spec, b.pos[0] + pdx, b.pos[1] + pdy, b.yaw, false)?;
                        (pdx, pdy)
                    }
                };
                disp.push(d);
            }
        }
        Ok(w)
    }

    /// Where the table of site `name` (default: the start site) lies in the robot frame of the
    /// base at its start: the offset from that site's docking frame.
    fn site_offset(&self, name: Option<&str>) -> [f64; 2] {
        match name.and_then(|n| self.sites.iter().find(|s| s.name == n)) {
            Some(site) => [site.x - self.base[0], site.y - self.base[1]],
            None => [0.0, 0.0],
        }
    }

    /// Appends a body for `spec` at (x, y, yaw), settling it onto what is already placed.
    fn place(&mut self, spec: &ObjectSpec, x: f64, y: f64, yaw: f64, strict: bool) -> Result<(), SimError> {
        let shape = spec.shape().map_err(SimError::InvalidScene)?;
        let bad = |m: String| SimError::InvalidScene(format!("object '{}': {m}", spec.id));
        let rgb = parse_color(&spec.color).unwrap_or([128, 128, 128]);
        let mut b = Body {
            id: spec.id.clone(),
            name: spec.name.clone(),
            category: spec.category,
            color: spec.color.clone(),
            rgb,
            shape,
            pos: [x, y, 0.0],
            yaw,
            rests_on: None,
            inside: None,
            toppled: false,
            drawer: None,
            pressed: spec.pressed.unwrap_or(false),
            stain: None,
            face_id: spec.face_id.clone(),
            walks_to: spec.walks_to.as_ref().and_then(|n| self.sites.iter().position(|s| &s.name == n)),
        };
        if let crate::scene::Shape::Cuboid { sx, .. } = shape
            && spec.category == Category::Drawer
        {
            let travel = spec.travel.unwrap_or(0.8 * (sx - CABINET_WALL));
            let ext = if spec.open.unwrap_or(false) { travel } else { 0.0 };
            b.drawer = Some(DrawerMech { travel, ext });
        }
        let container = spec.inside.as_ref().and_then(|c| self.bodies.iter().position(|o| &o.id == c));
        if let Some(c) = container
            && self.bodies[c].category == Category::Drawer
        {
            let (interior, floor) = self.bodies[c].tray_interior().ok_or_else(|| bad("drawer has no tray".into()))?;
            if b.footprint().outline().iter().any(|&(px, py)| !interior.contains(px, py, 0.002)) {
                return Err(bad(format!(
                    "it does not fit inside the tray of drawer '{}' at ({x:.3}, {y:.3})",
                    self.bodies[c].id
                )));
            }
            b.pos[2] = floor;
            b.rests_on = Some(c);
            b.inside = Some(c);
        } else {
            let s = self.support_under(&b.footprint(), f64::INFINITY, &[]);
            b.pos[2] = s.z;
            if let Some((sb, _)) = s.part {
                b.rests_on = Some(sb);
                b.inside = if s.in_cavity { Some(sb) } else { self.bodies[sb].inside };
                if strict && !self.bodies[sb].footprint().contains(x, y, 0.0) && !s.in_cavity {
                    return Err(bad(format!("its centre is not over '{}', it would topple", self.bodies[sb].id)));
                }
            }
            if strict && container.is_some() && b.inside != container {
                return Err(bad(format!(
                    "`inside` is '{}' but at ({x:.3}, {y:.3}) it does not land in its opening",
                    spec.inside.as_deref().unwrap_or_default()
                )));
            }
        }
        if strict
            && let Some(z) = spec.z
            && (z - b.pos[2]).abs() > 0.005
        {
            return Err(bad(format!("`z` is {z:.3} but it would rest at {:.3}", b.pos[2])));
        }
        if spec.category == Category::Stain {
            b.init_stain(spec.clean.unwrap_or(false));
        }
        self.bodies.push(b);
        let i = self.bodies.len() - 1;
        if strict && let Some(j) = self.overlaps_any(i) {
            self.bodies.pop();
            return Err(bad(format!("it overlaps '{}'", self.bodies[j].id)));
        }
        Ok(())
    }

    /// An earlier body that body `i` interpenetrates (stains and containment excepted).
    fn overlaps_any(&self, i: usize) -> Option<usize> {
        (0..i).find(|&j| self.interpenetrate(i, j))
    }

    /// A body outside `group` that body `i` interpenetrates.
    pub(crate) fn overlapping_other(&self, i: usize, group: &[usize]) -> Option<usize> {
        (0..self.bodies.len()).find(|j| !group.contains(j) && self.interpenetrate(i, *j))
    }

    /// Whether bodies `i` and `j` occupy the same space (a stain, or one resting on or inside
    /// the other, does not count).
    fn interpenetrate(&self, i: usize, j: usize) -> bool {
        let (a, b) = (&self.bodies[i], &self.bodies[j]);
        if a.category == Category::Stain
            || b.category == Category::Stain
            || a.inside == Some(j)
            || a.rests_on == Some(j)
            || b.inside == Some(i)
            || b.rests_on == Some(i)
        {
            return false;
        }
        let vertical = a.pos[2] < b.top() - 0.002 && b.pos[2] < a.top() - 0.002;
        let (fa, fb) = (a.footprint(), b.footprint());
        vertical
            && (fa.samples(5, 0.001).iter().any(|&(x, y)| fb.contains(x, y, 0.0))
                || fb.samples(5, 0.001).iter().any(|&(x, y)| fa.contains(x, y, 0.0)))
    }

    /// Bodies moving with the gripper.
    pub(crate) fn held_members(&self) -> Vec<usize> {
        match &self.held {
            Held::Object { members, .. } => members.iter().map(|m| m.0).collect(),
            _ => Vec::new(),
        }
    }

    /// All parts except those of the held stack and of the bodies in `exclude`.
    pub(crate) fn parts(&self, exclude: &[usize]) -> Vec<Part> {
        let held = self.held_members();
        let mut out = Vec::with_capacity(self.bodies.len() + 2);
        for (i, b) in self.bodies.iter().enumerate() {
            if !held.contains(&i) && !exclude.contains(&i) {
                b.parts(i, &mut out);
            }
        }
        out
    }

    /// First surface along a ray (objects, then the table plane z = 0).
    pub(crate) fn cast(&self, parts: &[Part], o: V3, d: V3) -> (f64, Option<(usize, PartKind)>, [f64; 3], bool) {
        let mut best = (f64::INFINITY, None, [0.0, 0.0, 1.0], false);
        for p in parts {
            if let Some(h) = p.prism.raycast(o, d)
                && h.t < best.0
            {
                best = (h.t, Some((p.body, p.kind)), h.normal, h.in_cavity);
            }
        }
        if d[2] < 0.0 {
            let t = -o[2] / d[2];
            if t < best.0 {
                best = (t, None, [0.0, 0.0, 1.0], false);
            }
        }
        best
    }

    /// Highest supporting surface under a footprint, not higher than `below + 2 mm`. Stains do
    /// not support; `exclude` (and the held stack) are ignored.
    pub(crate) fn support_under(&self, fp: &Footprint, below: f64, exclude: &[usize]) -> Support {
        let parts = self.parts(exclude);
        let mut best = Support { z: 0.0, part: None, in_cavity: false };
        for (x, y) in fp.samples(5, 0.002) {
            for p in &parts {
                if self.bodies[p.body].category == Category::Stain || p.prism.z0 > below {
                    continue;
                }
                if let Some((s, cav)) = p.prism.surface_at(x, y)
                    && s <= below + 0.002
                    && s > best.z + 1e-9
                {
                    best = Support { z: s, part: Some((p.body, p.kind)), in_cavity: cav };
                }
            }
        }
        best
    }

    /// Appends an event to the log.
    pub(crate) fn log(&mut self, kind: EventKind) {
        let seq = self.events.len();
        self.events.push(Event { seq, time_s: self.time_s, kind });
    }

    /// Scene name.
    pub fn scene_name(&self) -> &str {
        &self.scene_name
    }

    /// Trial seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Camera intrinsics and placement (the home-pose camera).
    pub fn camera(&self) -> CameraInfo {
        CameraInfo::home()
    }

    /// Current tool pose.
    pub fn pose(&self) -> Pose {
        self.tool
    }

    /// Current gripper state.
    pub fn gripper(&self) -> GripState {
        GripState { closed: self.closed, holding: !matches!(self.held, Held::Nothing) }
    }

    /// The physical event log so far.
    pub fn events(&self) -> &[Event] {
        &self.events
    }

    /// Snapshot of everything: objects with pose and relations, gripper, arm, events.
    pub fn state(&self) -> SceneState {
        let held = self.held_members();
        let id = |i: Option<usize>| i.map(|i| self.bodies[i].id.clone());
        let objects = self
            .bodies
            .iter()
            .enumerate()
            .map(|(i, b)| ObjectState {
                id: b.id.clone(),
                name: b.name.clone(),
                category: b.category,
                color: b.color.clone(),
                shape: b.shape,
                position: b.pos.map(|v| (v * 1e6).round() / 1e6),
                yaw: (b.yaw * 1e6).round() / 1e6,
                rests_on: id(b.rests_on),
                inside: id(b.inside),
                held: held.contains(&i),
                toppled: b.toppled,
                drawer: b.drawer.map(|m| DrawerState {
                    extension: (m.ext * 1e6).round() / 1e6,
                    travel: m.travel,
                    open: b.drawer_is_open(),
                }),
                pressed: (b.category == Category::Button).then_some(b.pressed),
                clean: b.stain.as_ref().map(|s| s.clean),
                wiped_fraction: b.stain.as_ref().map(|s| (s.fraction() * 1e4).round() / 1e4),
                site: self.site_near([b.pos[0], b.pos[1]]).map(|k| self.sites[k].name.clone()),
                face_id: b.face_id.clone(),
            })
            .collect();
        SceneState {
            scene: self.scene_name.clone(),
            seed: self.seed,
            objects,
            held: match &self.held {
                Held::Object { body, .. } => Some(self.bodies[*body].id.clone()),
                _ => None,
            },
            held_handle: match &self.held {
                Held::Handle { drawer } => Some(self.bodies[*drawer].id.clone()),
                _ => None,
            },
            gripper: self.gripper(),
            arm: self.tool,
            motion_time_s: self.time_s,
            events: self.events.clone(),
            base_site: self.current_site(),
        }
    }
}
