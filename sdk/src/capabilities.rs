//! The host's capabilities as plain safe Rust functions.
//!
//! A pack only imports the interfaces whose functions it calls; the robot profile must grant
//! each of them or the pack does not load.

use crate::bindings::lightplanner::skill as wit;

pub use wit::types::{CapabilityError, Detection, GripperState, Pose, Vec3};

impl Pose {
    /// A tool pointing straight down at `(x, y, z)`, the pose every tabletop motion uses.
    pub fn top_down(x: f64, y: f64, z: f64) -> Self {
        Self { x, y, z, roll: std::f64::consts::PI, pitch: 0.0, yaw: 0.0 }
    }
}

/// The camera and the open-vocabulary detector.
pub mod perception {
    use super::wit::perception as imp;
    pub use super::wit::types::CameraInfo;
    use super::{CapabilityError, Detection, Vec3};

    /// Every visible object matching `query`; empty when none.
    pub fn detect(query: &str) -> Result<Vec<Detection>, CapabilityError> {
        imp::detect(query)
    }

    /// The robot-frame point seen at pixel `(u, v)`.
    pub fn pixel_to_point(u: f64, v: f64) -> Result<Vec3, CapabilityError> {
        imp::pixel_to_point(u, v)
    }

    /// Depth in metres along the optical axis at pixel `(u, v)`.
    pub fn depth_at(u: f64, v: f64) -> Result<f64, CapabilityError> {
        imp::depth_at(u, v)
    }

    /// The camera model boxes and depths refer to.
    pub fn camera() -> CameraInfo {
        imp::camera()
    }

    /// Detections as every seeing skill returns them to the planner: label, box
    /// `[x0, y0, x1, y1]` in whole pixels, score to two decimals. One format, so the planner's
    /// memory and the box check treat 2dDetection, search and the rest alike.
    pub fn detections_json(found: &[Detection]) -> Vec<serde_json::Value> {
        found
            .iter()
            .map(|d| {
                let b = &d.bbox;
                serde_json::json!({
                    "label": d.label,
                    "box": [b.x0.round() as i64, b.y0.round() as i64, b.x1.round() as i64, b.y1.round() as i64],
                    "score": (d.score * 100.0).round() / 100.0,
                })
            })
            .collect()
    }
}

/// The arm and its gripper; every command passes the host's safety envelope first.
pub mod arm {
    use super::wit::arm as imp;
    use super::{CapabilityError, GripperState, Pose};

    /// Linear tool motion to `target` at `speed` m/s.
    pub fn move_linear(target: Pose, speed: f64) -> Result<(), CapabilityError> {
        imp::move_linear(target, speed)
    }

    /// Open the gripper.
    pub fn open_gripper() -> Result<GripperState, CapabilityError> {
        imp::open_gripper()
    }

    /// Close the gripper; `holding` tells whether it closed on something.
    pub fn close_gripper() -> Result<GripperState, CapabilityError> {
        imp::close_gripper()
    }

    /// Back to the home pose, where the camera sees the workspace.
    pub fn home() -> Result<(), CapabilityError> {
        imp::home()
    }

    /// The current tool pose.
    pub fn current_pose() -> Result<Pose, CapabilityError> {
        imp::current_pose()
    }

    /// The gripper's current state (closed, holding something).
    pub fn gripper() -> Result<GripperState, CapabilityError> {
        imp::gripper()
    }
}

/// Fine-grained feedback on a failure (the paper's VLM or human evaluator).
pub mod evaluator {
    pub use super::wit::types::Verdict;

    /// The evaluator's judgement of the step just done, if it has one.
    pub fn assess(context: &str) -> Option<Verdict> {
        super::wit::evaluator::assess(context)
    }
}

/// Diagnostics into the host's trace.
pub mod log {
    use super::wit::log as imp;
    use super::wit::types::Level;

    /// A debug message.
    pub fn debug(message: &str) {
        imp::log(Level::Debug, message);
    }

    /// An informational message.
    pub fn info(message: &str) {
        imp::log(Level::Info, message);
    }

    /// A warning.
    pub fn warn(message: &str) {
        imp::log(Level::Warn, message);
    }

    /// An error the skill recovered from.
    pub fn error(message: &str) {
        imp::log(Level::Error, message);
    }
}

/// The mobile base carrying the arm (WIT 0.2.0 on): sites, driving, following a person.
pub mod base {
    use super::wit::base as imp;
    pub use super::wit::types::Site;
    use super::{CapabilityError, Vec3};

    /// Every site the base can drive to.
    pub fn sites() -> Vec<Site> {
        imp::sites()
    }

    /// The site the base is at, if any.
    pub fn current_site() -> Option<String> {
        imp::current_site()
    }

    /// Drive to site `name` and dock there (the arm must be at home).
    pub fn navigate(name: &str) -> Result<(), CapabilityError> {
        imp::navigate(name)
    }

    /// Drive along the table so the robot-frame point `target` comes to the arm.
    pub fn approach(target: Vec3) -> Result<(), CapabilityError> {
        imp::approach(target)
    }

    /// Follow the person standing at `target` until they stop; the site where they stopped.
    pub fn follow(target: Vec3) -> Result<String, CapabilityError> {
        imp::follow(target)
    }
}

/// Face detection and identification (WIT 0.2.0 on).
pub mod faces {
    use super::CapabilityError;
    pub use super::wit::types::Face;

    /// Every face in view with the identity recognised.
    pub fn recognize() -> Result<Vec<Face>, CapabilityError> {
        super::wit::faces::recognize()
    }
}
