//! Runtime objects ("bodies") and the prisms ("parts") they are made of.
//!
//! Most bodies are one prism. A bowl or box is a prism with an open cavity (5 mm walls and
//! floor). A drawer is a cabinet (solid cuboid) plus, when pulled out, the exposed part of its
//! tray (an open cavity in front of the cabinet) plus a handle on the tray's front face.
//!
//! Drawer geometry, in the cabinet's local frame (yaw 0: local -x points at the robot):
//! the front face is at local x = -sx/2; the tray slides out along local -x by `ext`
//! (0..=travel); the exposed tray spans local x in [-sx/2 - ext, -sx/2], its width is
//! sy - 2 cm, from 1 cm above the cabinet bottom to 1 cm below its top, floor 1.5 cm above the
//! bottom. The handle is 2.5 cm deep, 8 cm wide (at most the tray width), 2 cm tall, centred on
//! the front face at mid height.

use crate::geometry::{Footprint, Prism, V3, rot};
use crate::scene::{Category, Shape};

/// Wall and floor thickness of open containers (bowls, boxes, trays).
pub(crate) const WALL: f64 = 0.005;
/// Cabinet wall thickness around the drawer tray.
pub(crate) const CABINET_WALL: f64 = 0.01;
/// Handle depth (how far it sticks out of the tray front).
pub(crate) const HANDLE_DEPTH: f64 = 0.025;
/// Handle half width.
pub(crate) const HANDLE_HALF_WIDTH: f64 = 0.04;
/// Handle half height.
pub(crate) const HANDLE_HALF_HEIGHT: f64 = 0.01;
/// How far a button cap gives way under the tool before it is solid.
pub(crate) const BUTTON_TRAVEL: f64 = 0.008;
/// Side of a stain coverage cell.
pub(crate) const STAIN_CELL: f64 = 0.004;

/// Which part of a body a prism is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum PartKind {
    /// The body itself (the cabinet, for a drawer).
    Main,
    /// The exposed part of a pulled-out drawer tray.
    Tray,
    /// A drawer's handle.
    Handle,
}

/// One prism of a body.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Part {
    /// Index of the body in the world.
    pub body: usize,
    /// Which part.
    pub kind: PartKind,
    /// Its geometry.
    pub prism: Prism,
}

/// Sliding state of a drawer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct DrawerMech {
    /// Maximum extension.
    pub travel: f64,
    /// Current extension.
    pub ext: f64,
}

/// Wiping coverage of a stain: a grid of cells over its local bounding rectangle.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StainCover {
    /// Cells per row (local x).
    pub nx: usize,
    /// Rows (local y).
    pub ny: usize,
    /// Cell centres that lie inside the stain's footprint.
    pub inside: Vec<bool>,
    /// Cells swept by the tool at contact height.
    pub wiped: Vec<bool>,
    /// Whether the stain counts as clean.
    pub clean: bool,
}

impl StainCover {
    /// Fraction of the stain's cells wiped.
    pub(crate) fn fraction(&self) -> f64 {
        let total = self.inside.iter().filter(|&&b| b).count().max(1);
        let done = self.inside.iter().zip(&self.wiped).filter(|(i, w)| **i && **w).count();
        done as f64 / total as f64
    }
}

/// An object in the running world.
#[derive(Debug, Clone)]
pub(crate) struct Body {
    /// Scene id.
    pub id: String,
    /// Name / label.
    pub name: String,
    /// Kind.
    pub category: Category,
    /// Colour as written in the scene.
    pub color: String,
    /// Colour for rendering.
    pub rgb: [u8; 3],
    /// Solid.
    pub shape: Shape,
    /// Bottom centre.
    pub pos: V3,
    /// Rotation about z.
    pub yaw: f64,
    /// Body it rests on (`None`: the table, or held).
    pub rests_on: Option<usize>,
    /// Container it is inside.
    pub inside: Option<usize>,
    /// Whether it fell over.
    pub toppled: bool,
    /// Drawer mechanism.
    pub drawer: Option<DrawerMech>,
    /// Button state.
    pub pressed: bool,
    /// Stain coverage.
    pub stain: Option<StainCover>,
    /// Person only: face id.
    pub face_id: Option<String>,
    /// Person only: index of the site they walk to when followed.
    pub walks_to: Option<usize>,
}

impl Body {
    /// Top height.
    pub(crate) fn top(&self) -> f64 {
        self.pos[2] + self.shape.height()
    }

    /// Footprint at the current pose.
    pub(crate) fn footprint(&self) -> Footprint {
        match self.shape {
            Shape::Cuboid { sx, sy, .. } => {
                Footprint::Rect { cx: self.pos[0], cy: self.pos[1], yaw: self.yaw, hx: sx / 2.0, hy: sy / 2.0 }
            }
            Shape::Cylinder { radius, .. } => Footprint::Circle { cx: self.pos[0], cy: self.pos[1], r: radius },
        }
    }

    /// Unit vector (x, y) in which the drawer slides open.
    pub(crate) fn drawer_axis(&self) -> (f64, f64) {
        rot(-1.0, 0.0, self.yaw)
    }

    fn local_rect(&self, lx: f64, ly: f64, hx: f64, hy: f64) -> Footprint {
        let (dx, dy) = rot(lx, ly, self.yaw);
        Footprint::Rect { cx: self.pos[0] + dx, cy: self.pos[1] + dy, yaw: self.yaw, hx, hy }
    }

    fn cabinet_dims(&self) -> (f64, f64, f64) {
        match self.shape {
            Shape::Cuboid { sx, sy, sz } => (sx, sy, sz),
            Shape::Cylinder { radius, height } => (2.0 * radius, 2.0 * radius, height),
        }
    }

    /// Inner footprint and floor height of the whole drawer tray (also the part inside the
    /// cabinet) at the current extension.
    pub(crate) fn tray_interior(&self) -> Option<(Footprint, f64)> {
        let m = self.drawer?;
        let (sx, sy, _) = self.cabinet_dims();
        let depth = sx - CABINET_WALL;
        let lx = -sx / 2.0 - m.ext + depth / 2.0;
        let fp = self.local_rect(lx, 0.0, depth / 2.0 - WALL, sy / 2.0 - CABINET_WALL - WALL);
        Some((fp, self.pos[2] + CABINET_WALL + WALL))
    }

    /// The exposed tray prism (only when pulled out by more than 5 mm).
    pub(crate) fn tray_prism(&self) -> Option<Prism> {
        let m = self.drawer?;
        if m.ext <= 0.005 {
            return None;
        }
        let (sx, sy, sz) = self.cabinet_dims();
        let fp = self.local_rect(-sx / 2.0 - m.ext / 2.0, 0.0, m.ext / 2.0, sy / 2.0 - CABINET_WALL);
        let z0 = self.pos[2] + CABINET_WALL;
        Some(Prism { fp, z0, z1: self.pos[2] + sz - CABINET_WALL, cavity: Some((fp.grown(-WALL), z0 + WALL)) })
    }

    /// The handle prism.
    pub(crate) fn handle_prism(&self) -> Option<Prism> {
        let m = self.drawer?;
        let (sx, sy, sz) = self.cabinet_dims();
        let hy = HANDLE_HALF_WIDTH.min(sy / 2.0 - CABINET_WALL);
        let fp = self.local_rect(-sx / 2.0 - m.ext - HANDLE_DEPTH / 2.0, 0.0, HANDLE_DEPTH / 2.0, hy);
        let zc = self.pos[2] + sz / 2.0;
        Some(Prism { fp, z0: zc - HANDLE_HALF_HEIGHT, z1: zc + HANDLE_HALF_HEIGHT, cavity: None })
    }

    /// The main prism (cabinet for drawers, with cavity for bowls and boxes).
    pub(crate) fn main_prism(&self) -> Prism {
        let fp = self.footprint();
        let (z0, z1) = (self.pos[2], self.top());
        let cavity = matches!(self.category, Category::Bowl | Category::Box).then(|| (fp.grown(-WALL), z0 + WALL));
        Prism { fp, z0, z1, cavity }
    }

    /// All parts of this body.
    pub(crate) fn parts(&self, index: usize, out: &mut Vec<Part>) {
        out.push(Part { body: index, kind: PartKind::Main, prism: self.main_prism() });
        if let Some(p) = self.tray_prism() {
            out.push(Part { body: index, kind: PartKind::Tray, prism: p });
        }
        if let Some(p) = self.handle_prism() {
            out.push(Part { body: index, kind: PartKind::Handle, prism: p });
        }
    }

    /// Whether the drawer counts as open (extended at least 80% of its travel).
    pub(crate) fn drawer_is_open(&self) -> bool {
        self.drawer.is_some_and(|m| m.ext >= 0.8 * m.travel - 1e-9)
    }

    /// Creates the coverage grid of a stain.
    pub(crate) fn init_stain(&mut self, clean: bool) {
        let fp = self.footprint();
        let (hx, hy) = match fp {
            Footprint::Rect { hx, hy, .. } => (hx, hy),
            Footprint::Circle { r, .. } => (r, r),
        };
        let nx = ((2.0 * hx / STAIN_CELL).ceil() as usize).max(1);
        let ny = ((2.0 * hy / STAIN_CELL).ceil() as usize).max(1);
        let mut inside = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let (lx, ly) = self.stain_cell_local(i, j, nx, ny, hx, hy);
                let (dx, dy) = rot(lx, ly, self.yaw);
                inside.push(fp.contains(self.pos[0] + dx, self.pos[1] + dy, 0.0));
            }
        }
        let wiped = vec![clean; nx * ny];
        self.stain = Some(StainCover { nx, ny, inside, wiped, clean });
    }

    fn stain_cell_local(&self, i: usize, j: usize, nx: usize, ny: usize, hx: f64, hy: f64) -> (f64, f64) {
        let lx = -hx + (i as f64 + 0.5) * (2.0 * hx / nx as f64);
        let ly = -hy + (j as f64 + 0.5) * (2.0 * hy / ny as f64);
        (lx, ly)
    }

    /// World (x, y) of each stain cell centre, in grid order.
    pub(crate) fn stain_cells(&self) -> Vec<(f64, f64)> {
        let Some(s) = &self.stain else {
            return Vec::new();
        };
        let (hx, hy) = match self.footprint() {
            Footprint::Rect { hx, hy, .. } => (hx, hy),
            Footprint::Circle { r, .. } => (r, r),
        };
        let mut out = Vec::with_capacity(s.nx * s.ny);
        for j in 0..s.ny {
            for i in 0..s.nx {
                let (lx, ly) = self.stain_cell_local(i, j, s.nx, s.ny, hx, hy);
                let (dx, dy) = rot(lx, ly, self.yaw);
                out.push((self.pos[0] + dx, self.pos[1] + dy));
            }
        }
        out
    }
}
