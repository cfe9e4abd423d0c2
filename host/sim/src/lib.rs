//! `lightplanner-sim`: the simulated tabletop world behind lightplanner's perception and arm
//! capabilities. Pure Rust and deterministic given a scene, a seed and the call sequence.
//!
//! Robot frame: metres and radians, origin at the arm base on the table top, z up, +x away
//! from the base, +y to the robot's left; the table top is z = 0. The arm is UR3-like (reach
//! 0.50 m horizontal / 0.55 m 3-D, tool tip 0..=0.60 m high, at most 0.25 m/s); home is the tool
//! at (0.25, 0, 0.40) pointing down. The eye-in-hand camera (640x480, fx = fy = 615,
//! cx = 320, cy = 240) sits 5 cm behind the tool, looking straight down; perception always
//! uses the home-pose camera. See the modules for the physical rules:
//! [`grasp`] (grasp, release, stacking, containment, toppling), [`motion`] (contact, drawers,
//! buttons, wiping), [`push`] (sliding a block), [`mobile`] (sites, the base, people), [`perception`] (query matching, visibility,
//! drawer detections, noise),
//! [`scene`] (file format), [`evaluate`] (feedback), [`protocols`] (the skills' motions).

#![warn(missing_docs)]

pub mod arm;
mod body;
pub mod camera;
pub mod error;
pub mod evaluate;
mod geometry;
pub mod grasp;
pub mod mobile;
pub mod motion;
pub mod perception;
pub mod protocols;
pub mod push;
pub mod render;
pub mod scene;
pub mod state;
mod world;

pub use arm::{GripState, HOME, Pose};
pub use camera::CameraInfo;
pub use error::SimError;
pub use mobile::{Face, SiteInfo};
pub use perception::Detection;
pub use scene::{Category, ObjectSpec, Scene, Shape, SiteSpec};
pub use state::{DrawerState, Event, EventKind, ObjectState, SceneState};
pub use world::World;
