//! The safety envelope the host enforces on every arm command, whatever the backend: finite
//! numbers, the workspace box, the table plane, the reach and the speed limit. A real backend
//! gets the same limits as the simulator because the check is here, not there.

use super::backend::Pose;
use serde::Deserialize;

/// Where the tool may go and how fast, in the robot frame (metres, m/s).
#[derive(Debug, Clone, Copy, Deserialize, serde::Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SafetyEnvelope {
    /// Largest horizontal distance of the tool from the base.
    pub reach: f64,
    /// Workspace box, x range.
    pub x: [f64; 2],
    /// Workspace box, y range.
    pub y: [f64; 2],
    /// Workspace box, z range; the lower bound is the table plane.
    pub z: [f64; 2],
    /// Largest tool speed.
    pub max_speed: f64,
}

/// Check a linear move against the envelope; `Err` carries the reason for the planner.
pub fn check_move(envelope: &SafetyEnvelope, target: &Pose, speed: f64) -> Result<(), String> {
    if let Some(bad) = target.components().iter().chain([&speed]).find(|v| !v.is_finite()) {
        return Err(format!("the command contains a non-finite number ({bad})"));
    }
    if speed <= 0.0 {
        return Err(format!("speed {speed:.3} m/s must be positive"));
    }
    if speed > envelope.max_speed {
        return Err(format!("speed {speed:.3} m/s exceeds the limit of {:.3} m/s", envelope.max_speed));
    }
    let position = format!("({:.3}, {:.3}, {:.3})", target.x, target.y, target.z);
    if target.z < envelope.z[0] {
        return Err(format!("target {position} is below the table plane (z >= {:.3})", envelope.z[0]));
    }
    let inside = |v: f64, [lo, hi]: [f64; 2]| (lo..=hi).contains(&v);
    if !inside(target.x, envelope.x) || !inside(target.y, envelope.y) || !inside(target.z, envelope.z) {
        return Err(format!(
            "target {position} is outside the workspace box x {:?}, y {:?}, z {:?}",
            envelope.x, envelope.y, envelope.z
        ));
    }
    let horizontal = target.x.hypot(target.y);
    if horizontal > envelope.reach {
        return Err(format!(
            "target {position} is outside the arm's reach ({horizontal:.3} m > {:.2} m)",
            envelope.reach
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn envelope() -> SafetyEnvelope {
        SafetyEnvelope { reach: 0.5, x: [-0.5, 0.5], y: [-0.5, 0.5], z: [0.0, 0.6], max_speed: 0.25 }
    }

    fn pose(x: f64, y: f64, z: f64) -> Pose {
        Pose { x, y, z, roll: std::f64::consts::PI, pitch: 0.0, yaw: 0.0 }
    }

    #[test]
    fn accepts_a_move_inside() {
        assert_eq!(check_move(&envelope(), &pose(0.3, 0.1, 0.1), 0.1), Ok(()));
    }

    #[test]
    fn refuses_each_violation_with_its_reason() {
        let e = envelope();
        assert!(check_move(&e, &pose(f64::NAN, 0.0, 0.1), 0.1).unwrap_err().contains("non-finite"));
        assert!(check_move(&e, &pose(0.3, 0.0, -0.01), 0.1).unwrap_err().contains("below the table"));
        assert!(check_move(&e, &pose(0.45, 0.3, 0.1), 0.1).unwrap_err().contains("reach"));
        assert!(check_move(&e, &pose(0.3, 0.0, 0.7), 0.1).unwrap_err().contains("workspace box"));
        assert!(check_move(&e, &pose(0.3, 0.0, 0.1), 0.3).unwrap_err().contains("exceeds the limit"));
        assert!(check_move(&e, &pose(0.3, 0.0, 0.1), f64::INFINITY).unwrap_err().contains("non-finite"));
    }
}
