//! Motion primitives shared by the action skills: box -> 3-D point, linear moves with the
//! approach height, and turning capability errors into planner feedback.

use lightplanner_sdk::{CapabilityError, PixelBox, Pose, Vec3, arm, evaluator, perception};

/// Height above a target the tool approaches from and retreats to (metres).
pub const APPROACH: f64 = 0.10;
/// Cruise speed for every linear move (m/s), well under the UR3 limit.
pub const SPEED: f64 = 0.10;

/// A failure the skill reports to the planner as feedback.
pub struct Failure(pub String);

impl From<CapabilityError> for Failure {
    fn from(err: CapabilityError) -> Self {
        Failure(describe(&err))
    }
}

/// A sentence for the planner from a capability error.
pub fn describe(err: &CapabilityError) -> String {
    match err {
        CapabilityError::Denied(why) => format!("The robot refused the motion: {why}"),
        CapabilityError::Refused(why) => format!("The motion failed: {why}"),
        CapabilityError::Timeout(why) => format!("The robot did not answer in time: {why}"),
        CapabilityError::Unavailable(why) => format!("The robot is unavailable: {why}"),
    }
}

/// The robot-frame point at the centre of `bbox`, read from the depth map (GetPickPos).
pub fn point_at_centre(bbox: &PixelBox) -> Result<Vec3, Failure> {
    let (u, v) = bbox.centre();
    Ok(perception::pixel_to_point(u, v)?)
}

/// A linear move of the top-down tool to `(x, y, z)`.
pub fn move_to(x: f64, y: f64, z: f64) -> Result<(), Failure> {
    Ok(arm::move_linear(Pose::top_down(x, y, z), SPEED)?)
}

/// Move above `p` at the approach height, then down to height `z`.
pub fn approach(p: &Vec3, z: f64) -> Result<(), Failure> {
    move_to(p.x, p.y, p.z + APPROACH)?;
    move_to(p.x, p.y, z)
}

/// Straight up to the approach height above `p`, then home, so the camera sees the scene again.
pub fn retreat(p: &Vec3) -> Result<(), Failure> {
    move_to(p.x, p.y, p.z + APPROACH)?;
    Ok(arm::home()?)
}

/// Best effort to leave the arm safe after a failure part-way: up, then home.
pub fn recover() {
    if let Ok(pose) = arm::current_pose() {
        let _ = arm::move_linear(Pose::top_down(pose.x, pose.y, pose.z + 0.05), SPEED);
    }
    let _ = arm::home();
}

/// Feedback for a failed physical step: our own sentence plus the evaluator's, if it has one.
pub fn with_evaluation(what: &str, context: &str) -> String {
    match evaluator::assess(context) {
        Some(verdict) if !verdict.feedback.is_empty() => format!("{what} {}", sentence(&verdict.feedback)),
        _ => what.to_string(),
    }
}

/// Ask the evaluator whether the step achieved its purpose; no opinion counts as success.
pub fn check_with_evaluator(context: &str) -> Result<Option<String>, Failure> {
    match evaluator::assess(context) {
        Some(verdict) if !verdict.success => Err(Failure(sentence(&verdict.feedback))),
        Some(verdict) if !verdict.feedback.is_empty() => Ok(Some(verdict.feedback)),
        _ => Ok(None),
    }
}

/// `text` as a sentence: capital first letter, final full stop.
fn sentence(text: &str) -> String {
    let mut chars = text.trim().chars();
    let mut out: String = chars.next().map(|c| c.to_uppercase().collect()).unwrap_or_default();
    out.extend(chars);
    if !out.ends_with(['.', '!', '?']) {
        out.push('.');
    }
    out
}
