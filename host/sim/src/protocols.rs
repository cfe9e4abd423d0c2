//! Reference implementations of the skills' motion protocols, in Rust against the World API.
//!
//! The WASM skills perform exactly these primitive sequences through the host capabilities;
//! tests and native baselines use these to exercise the physical rules. Every function takes
//! the detection box the planner chose; `p` is `pixel_to_point` of its centre.

use crate::arm::{GripState, Pose};
use crate::error::SimError;
use crate::world::World;

/// Tool speed the skills use, m/s.
pub const SPEED: f64 = 0.2;
/// Spacing of wiping passes, metres.
pub const WIPE_PASS_SPACING: f64 = 0.015;

fn centre_point(w: &World, bbox: [f64; 4]) -> Result<[f64; 3], SimError> {
    w.pixel_to_point((bbox[0] + bbox[2]) / 2.0, (bbox[1] + bbox[3]) / 2.0)
}

/// pick(object, box): open; above p; down to max(p.z - 1.5 cm, 5 mm); close; up; home.
pub fn pick(w: &mut World, bbox: [f64; 4]) -> Result<GripState, SimError> {
    let p = centre_point(w, bbox)?;
    w.gripper_open()?;
    w.move_linear(Pose::down(p[0], p[1], p[2] + 0.10), SPEED)?;
    w.move_linear(Pose::down(p[0], p[1], (p[2] - 0.015).max(0.005)), SPEED)?;
    let g = w.gripper_close()?;
    w.move_linear(Pose::down(p[0], p[1], p[2] + 0.10), SPEED)?;
    w.home()?;
    Ok(g)
}

/// put(object1, object2, box of object2): above p; down to p.z + 3 cm; open; up; home.
pub fn put(w: &mut World, bbox: [f64; 4]) -> Result<(), SimError> {
    let p = centre_point(w, bbox)?;
    w.move_linear(Pose::down(p[0], p[1], p[2] + 0.10), SPEED)?;
    w.move_linear(Pose::down(p[0], p[1], p[2] + 0.03), SPEED)?;
    w.gripper_open()?;
    w.move_linear(Pose::down(p[0], p[1], p[2] + 0.10), SPEED)?;
    w.home()
}

fn drawer(w: &mut World, bbox: [f64; 4], dx: f64) -> Result<(), SimError> {
    let p = centre_point(w, bbox)?;
    w.gripper_open()?;
    w.move_linear(Pose::down(p[0], p[1], p[2] + 0.10), SPEED)?;
    w.move_linear(Pose::down(p[0], p[1], p[2] - 0.01), SPEED)?;
    w.gripper_close()?;
    w.move_linear(Pose::down(p[0] + dx, p[1], p[2] - 0.01), SPEED)?;
    w.gripper_open()?;
    let now = w.pose();
    w.move_linear(Pose::down(now.x, now.y, p[2] + 0.10), SPEED)?;
    w.home()
}

/// open(object, box of the handle): grasp the handle, pull 10 cm toward the robot, release
/// (the tabletop pack's distance: 15 cm would leave the ur3-tabletop workspace).
pub fn open_drawer(w: &mut World, bbox: [f64; 4]) -> Result<(), SimError> {
    drawer(w, bbox, -0.10)
}

/// close(object, box of the handle): grasp the handle, push 10 cm away, release.
pub fn close_drawer(w: &mut World, bbox: [f64; 4]) -> Result<(), SimError> {
    drawer(w, bbox, 0.10)
}

/// pushButton(object, box): close the fingers; above p; down to p.z - 5 mm; up; home.
pub fn push_button(w: &mut World, bbox: [f64; 4]) -> Result<(), SimError> {
    let p = centre_point(w, bbox)?;
    w.gripper_close()?;
    w.move_linear(Pose::down(p[0], p[1], p[2] + 0.10), SPEED)?;
    w.move_linear(Pose::down(p[0], p[1], p[2] - 0.005), SPEED)?;
    w.move_linear(Pose::down(p[0], p[1], p[2] + 0.10), SPEED)?;
    w.home()
}

/// wipe(object, box): close the fingers; serpentine over the box (corner points) at the
/// surface height of the box centre, passes 1.5 cm apart along x; up; home.
pub fn wipe(w: &mut World, bbox: [f64; 4]) -> Result<(), SimError> {
    let p = centre_point(w, bbox)?;
    let (u0, v0) = (bbox[0].clamp(0.0, 639.0), bbox[1].clamp(0.0, 479.0));
    let (u1, v1) = (bbox[2].clamp(0.0, 639.0), bbox[3].clamp(0.0, 479.0));
    let corners =
        [w.pixel_to_point(u0, v0)?, w.pixel_to_point(u1, v0)?, w.pixel_to_point(u0, v1)?, w.pixel_to_point(u1, v1)?];
    let xs = corners.iter().map(|c| c[0]);
    let ys = corners.iter().map(|c| c[1]);
    let (xmin, xmax) = (xs.clone().fold(f64::INFINITY, f64::min), xs.fold(f64::NEG_INFINITY, f64::max));
    let (ymin, ymax) = (ys.clone().fold(f64::INFINITY, f64::min), ys.fold(f64::NEG_INFINITY, f64::max));
    let z = p[2];
    w.gripper_close()?;
    w.move_linear(Pose::down(xmin, ymin, z + 0.10), SPEED)?;
    w.move_linear(Pose::down(xmin, ymin, z), SPEED)?;
    let passes = (((xmax - xmin) / WIPE_PASS_SPACING).ceil() as usize).max(1);
    for i in 0..=passes {
        let x = xmin + (xmax - xmin) * i as f64 / passes as f64;
        let (ya, yb) = if i % 2 == 0 { (ymin, ymax) } else { (ymax, ymin) };
        w.move_linear(Pose::down(x, ya, z), SPEED)?;
        w.move_linear(Pose::down(x, yb, z), SPEED)?;
    }
    let now = w.pose();
    w.move_linear(Pose::down(now.x, now.y, z + 0.10), SPEED)?;
    w.home()
}
