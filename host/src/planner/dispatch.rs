//! One checked call of a skill, whoever asks for it: the planner's parsed reply or an MCP
//! client's `tools/call`. The arguments are checked against the skill's schema, then against
//! the box-reference rule (a box must be one a detection returned), then a motion is put to
//! the operator when approval is on, and only then does the robot run it in its sandbox
//! (grants, feasibility, the safety envelope: [`Robot::call`]). Both controllers go through
//! here, so neither can move the arm on a call the other would refuse.

use super::references;
use crate::action::ParsedAction;
use crate::memory::{Candidate, Moved};
use crate::outcome::{Cause, Outcome, Violation};
use crate::robot::Robot;
use std::time::Instant;

/// What the operator said about an arm action (`--approve`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Approval {
    /// Run it.
    Yes,
    /// Skip it; the model is told.
    No,
    /// End the run (the arm goes home).
    Stop,
}

/// What the checks before dispatch found.
#[derive(Debug, Clone)]
pub struct Checked {
    /// The schema's violations; `None`: the robot has no such skill.
    pub schema: Option<Vec<Violation>>,
    /// Box arguments no detection returned (checked only when the schema holds).
    pub unsourced: Vec<Violation>,
}

impl Checked {
    /// Whether the call may run: a known skill, its schema met, its boxes detected.
    pub fn valid(&self) -> bool {
        self.schema.as_ref().is_some_and(Vec::is_empty) && self.unsourced.is_empty()
    }

    /// Every violation, the schema's first.
    pub fn violations(&self) -> Vec<Violation> {
        let mut all = self.schema.clone().unwrap_or_default();
        all.extend(self.unsourced.iter().cloned());
        all
    }
}

/// Check `action` on `robot`, with `candidates` the boxes detections have returned so far.
pub fn check(robot: &Robot, action: &ParsedAction, candidates: &[Candidate]) -> Checked {
    let schema = robot.validate(&action.name, &action.arguments);
    let mut unsourced = Vec::new();
    if schema.as_ref().is_some_and(Vec::is_empty) {
        unsourced = references::check(action, &robot.detection_sources(&action.name), candidates);
    }
    Checked { schema, unsourced }
}

/// The trace's `action` event of a checked action at `step` (its violations, validity and pack).
pub fn action_event(robot: &Robot, step: usize, action: &ParsedAction, checked: &Checked) -> crate::trace::Event {
    crate::trace::Event::Action {
        step,
        action: Some(action.clone()),
        parse_error: None,
        violations: checked.violations(),
        valid: checked.valid(),
        pack: crate::trace::PackProvenance::of(robot, &action.name),
    }
}

/// What a dispatched call left.
#[derive(Debug, Clone)]
pub struct Dispatched {
    /// The skill's outcome, or why the host refused the call.
    pub outcome: Outcome,
    /// Whether a skill ran (`false`: refused before anything moved).
    pub executed: bool,
    /// What the call moved that earlier detections saw.
    pub moved: Moved,
    /// How long the skill ran (ms), when it ran.
    pub skill_ms: Option<f64>,
}

impl Dispatched {
    fn refused(outcome: Outcome) -> Self {
        Self { outcome, executed: false, moved: Moved::default(), skill_ms: None }
    }
}

/// Someone who says yes or no to a motion before it runs (`--approve`).
pub type Approver<'a> = &'a mut dyn FnMut(&ParsedAction) -> Approval;

/// Whoever writes a motion's intent down before it runs (the planner's journal); an error
/// means it could not be kept, and then nothing moves.
pub type Journal<'a> = &'a mut dyn FnMut(&ParsedAction) -> Result<(), String>;

/// Dispatch `action`, checked as `checked` says. A motion is put to `approve` first when one
/// is given, then its intent to `journal`. `None`: the operator stopped (nothing ran).
pub fn dispatch(
    robot: &Robot,
    action: &ParsedAction,
    checked: &Checked,
    approve: Option<Approver<'_>>,
    journal: Option<Journal<'_>>,
) -> Option<Dispatched> {
    if !checked.unsourced.is_empty() {
        return Some(Dispatched::refused(Outcome::invalid_args(&action.name, checked.unsourced.clone())));
    }
    if robot.pack_of(&action.name).is_none() {
        let known = robot.skill_names().join(", ");
        let why = format!("There is no function '{}'. The functions are: {known}.", action.name);
        return Some(Dispatched::refused(Outcome::host_failure(&action.name, Cause::InvalidArgs, why)));
    }
    let valid = checked.valid();
    if valid && robot.role(&action.name).moves() {
        match approve.map_or(Approval::Yes, |ask| ask(action)) {
            Approval::Yes => {}
            Approval::No => {
                let why = "The operator declined this action; choose another or call taskFinish.";
                return Some(Dispatched::refused(Outcome::host_failure(&action.name, Cause::Denied, why)));
            }
            Approval::Stop => return None,
        }
        if let Some(Err(why)) = journal.map(|write| write(action)) {
            let why = format!("The journal could not be written ({why}); nothing was moved.");
            return Some(Dispatched::refused(Outcome::host_failure(&action.name, Cause::Denied, why)));
        }
    }
    let held_before = robot.gripper_holding();
    let t = Instant::now();
    // An invalid call still goes through `Robot::call`, which refuses it before any WASM runs
    // and words the violations the same way everywhere, as it does an infeasible one.
    let outcome = match robot.call(&action.name, &action.arguments) {
        Ok(outcome) => outcome,
        // The packs were swapped between the check and the call.
        Err(unknown) => Outcome::host_failure(&action.name, Cause::InvalidArgs, unknown.to_string()),
    };
    let executed = valid && !outcome.refused_before_dispatch();
    let skill_ms = executed.then(|| t.elapsed().as_secs_f64() * 1000.0);
    let moved = match (executed, outcome.is_success()) {
        (true, true) => moved_by(robot, action, held_before),
        (true, false) => Moved { in_vain: grasped_in_vain(robot, action, held_before), ..Moved::default() },
        (false, _) => Moved::default(),
    };
    Some(Dispatched { outcome, executed, moved, skill_ms })
}

/// The box of a failed call that acts on a graspable object with an empty gripper and left it
/// empty (a grasp that closed on nothing there, a push that found nothing to push).
fn grasped_in_vain(robot: &Robot, action: &ParsedAction, held_before: Option<bool>) -> Option<[f64; 4]> {
    let grasps = robot.annotated().of(&action.name).is_some_and(|a| {
        a.requires.contains(&crate::annotation::Condition::HandEmpty)
            && a.acts_on.contains(&crate::annotation::Kind::Graspable)
    });
    let source = robot.detection_sources(&action.name).into_iter().next()?;
    let bbox = crate::robot::feasible::box_of(&action.arguments, &source.field)?;
    (grasps && held_before == Some(false) && robot.gripper_holding() == Some(false)).then_some(bbox)
}

/// What a successful call moved: the object its box showed when the gripper was empty before
/// and holds something now, the drawer its box showed when the skill opens or closes one, the
/// object a release put something on; or nothing, for a press or a wipe with an empty gripper.
fn moved_by(robot: &Robot, action: &ParsedAction, held_before: Option<bool>) -> Moved {
    let source = robot.detection_sources(&action.name).into_iter().next();
    let Some(bbox) = source.and_then(|s| crate::robot::feasible::box_of(&action.arguments, &s.field)) else {
        return Moved::default();
    };
    let holding = robot.gripper_holding();
    let took = (held_before == Some(false) && holding == Some(true)).then_some(bbox);
    let slides = robot.annotated().of(&action.name).is_some_and(|a| !a.effects.is_empty());
    let feasibility = robot.feasibility();
    let drawer = slides.then(|| feasibility.label_of(&bbox).map(crate::robot::feasible::drawer_of)).flatten();
    // Released onto something a pick may take: what lies there now is what was put.
    let released = held_before == Some(true) && holding == Some(false);
    let graspable = crate::annotation::Kind::Graspable;
    let pickable = |label: &str| feasibility.kinds.kinds_of(label).is_some_and(|kinds| kinds.contains(&graspable));
    let covered = (released && feasibility.label_of(&bbox).is_some_and(pickable)).then_some(bbox);
    let still = robot.annotated().of(&action.name).is_some_and(crate::annotation::Annotations::leaves_boxes)
        && held_before != Some(true)
        && took.is_none();
    Moved { took, drawer, covered, still, in_vain: None }
}
