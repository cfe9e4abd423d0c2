//! The UR3-like arm: tool pose, gripper state, workspace limits and target validation.

use serde::{Deserialize, Serialize};

use crate::error::SimError;

/// Tool pose in the robot frame: tip position (metres) and orientation (radians).
///
/// The simulated tool always points down; roll and pitch are recorded but do not change what
/// the tool touches. Yaw rotates a held object with the tool.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Tool tip x (forward from the base), metres.
    pub x: f64,
    /// Tool tip y (to the robot's left), metres.
    pub y: f64,
    /// Tool tip height above the table top, metres.
    pub z: f64,
    /// Rotation about x; PI means pointing down.
    pub roll: f64,
    /// Rotation about y.
    pub pitch: f64,
    /// Rotation about z.
    pub yaw: f64,
}

impl Pose {
    /// A downward-pointing pose at (x, y, z) with yaw 0.
    pub fn down(x: f64, y: f64, z: f64) -> Pose {
        Pose { x, y, z, roll: std::f64::consts::PI, pitch: 0.0, yaw: 0.0 }
    }

    /// The tip position as an array.
    pub fn position(&self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }
}

/// Gripper state as the arm capability reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct GripState {
    /// Whether the fingers are closed.
    pub closed: bool,
    /// Whether something (an object or a drawer handle) is between the closed fingers.
    pub holding: bool,
}

/// Home pose: tool above the middle of the workspace, pointing down.
pub const HOME: Pose = Pose { x: 0.25, y: 0.0, z: 0.40, roll: std::f64::consts::PI, pitch: 0.0, yaw: 0.0 };
/// Horizontal reach from the base axis, metres.
pub const REACH_HORIZONTAL: f64 = 0.50;
/// 3-D reach from the base origin, metres.
pub const REACH_3D: f64 = 0.55;
/// Highest allowed tool tip height, metres.
pub const CEILING: f64 = 0.60;
/// Maximum tool speed, m/s.
pub const MAX_SPEED: f64 = 0.25;
/// Widest object the fingers can close around, metres (Robotiq 2F-85 like).
pub const GRIPPER_OPENING: f64 = 0.085;

/// Checks a move request against the arm's limits; the error names the reason.
pub fn validate_move(target: &Pose, speed: f64) -> Result<(), SimError> {
    let vals = [target.x, target.y, target.z, target.roll, target.pitch, target.yaw];
    if vals.iter().any(|v| !v.is_finite()) {
        return Err(SimError::NotFinite(format!(
            "target pose ({}, {}, {}, roll {}, pitch {}, yaw {}) contains a non-finite number",
            target.x, target.y, target.z, target.roll, target.pitch, target.yaw
        )));
    }
    if !speed.is_finite() {
        return Err(SimError::NotFinite(format!("speed {speed} is not a finite number")));
    }
    if speed <= 0.0 {
        return Err(SimError::InvalidArgument(format!("speed {speed:.3} m/s must be positive")));
    }
    if speed > MAX_SPEED + 1e-9 {
        return Err(SimError::TooFast(format!(
            "speed {speed:.2} m/s exceeds the arm's maximum tool speed ({MAX_SPEED:.2} m/s)"
        )));
    }
    let at = format!("({:.2}, {:.2}, {:.2})", target.x, target.y, target.z);
    if target.z < 0.0 {
        return Err(SimError::BelowTable(format!(
            "target {at} is below the table top (z = 0); the tool tip cannot go under the table"
        )));
    }
    if target.z > CEILING {
        return Err(SimError::Unreachable(format!("target {at} is above the arm's ceiling (z = {CEILING:.2} m)")));
    }
    let h = target.x.hypot(target.y);
    if h > REACH_HORIZONTAL {
        return Err(SimError::Unreachable(format!(
            "target {at} is outside the arm's reach ({REACH_HORIZONTAL:.2} m); it is {h:.2} m from the base axis"
        )));
    }
    let r = h.hypot(target.z);
    if r > REACH_3D {
        return Err(SimError::Unreachable(format!(
            "target {at} is outside the arm's reach ({REACH_3D:.2} m from the base); it is {r:.2} m away"
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits() {
        assert!(validate_move(&HOME, MAX_SPEED).is_ok());
        let e = validate_move(&Pose::down(0.61, 0.0, 0.1), 0.1).unwrap_err();
        assert_eq!(
            e.to_string(),
            "target (0.61, 0.00, 0.10) is outside the arm's reach (0.50 m); it is 0.61 m from the base axis"
        );
        assert!(matches!(validate_move(&Pose::down(0.3, 0.0, -0.01), 0.1), Err(SimError::BelowTable(_))));
        assert!(matches!(validate_move(&Pose::down(0.3, 0.0, 0.1), 0.4), Err(SimError::TooFast(_))));
        assert!(matches!(validate_move(&Pose::down(0.3, 0.0, 0.65), 0.1), Err(SimError::Unreachable(_))));
        assert!(matches!(validate_move(&Pose::down(0.45, 0.0, 0.35), 0.1), Err(SimError::Unreachable(_))));
        assert!(matches!(validate_move(&Pose::down(f64::NAN, 0.0, 0.3), 0.1), Err(SimError::NotFinite(_))));
        assert!(matches!(validate_move(&HOME, 0.0), Err(SimError::InvalidArgument(_))));
    }
}
