//! `lightplanner replay TRACE`: re-execute a trace's actions in a fresh simulator built from
//! its `start` event, and say whether every outcome — and the goal verdict — came out the same.
//! The model is not involved: this checks the world and the skills, not the planner.
//!
//! It also checks that the trace is what a run wrote: its hash chain holds (`trace::chain`),
//! it ends with `end`, every action is what its recorded model output parses to, and no action
//! uses a box that no detection of the replay returned (such an action is refused, not run).

use crate::diagnostic::Diagnostic;
use crate::goal;
use crate::memory::{Memory, MemoryMode, StepRecord};
use crate::outcome::Outcome;
use crate::robot::{LoadError, WorldError};
use crate::trace::{self, Event, PackProvenance, Seal, TraceError};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// One step whose outcome differs from the recording.
#[derive(Debug, Clone, Serialize)]
pub struct Mismatch {
    /// 1-based step.
    pub step: usize,
    /// What the trace says happened.
    pub recorded: Outcome,
    /// What happened now.
    pub replayed: Outcome,
}

/// The verdict of a replay.
#[derive(Debug, Clone, Serialize)]
pub struct RerunReport {
    /// The trace.
    pub trace: String,
    /// Actions re-executed.
    pub actions: usize,
    /// Steps that came out differently.
    pub mismatches: Vec<Mismatch>,
    /// The recorded run's success, from its `end` event (none when the run did not end).
    pub recorded_success: Option<bool>,
    /// Whether the goal holds after the replay (none without goal predicates).
    pub goal_met: Option<bool>,
    /// Every outcome equal, the goal verdict unchanged, and the trace untouched and whole.
    pub same: bool,
    /// Whether the hash chain holds.
    #[serde(flatten)]
    pub seal: Seal,
    /// Whether the trace ends with its `end` event (a trace cut before it is incomplete).
    pub complete: bool,
    /// What the trace holds that its run cannot have written.
    pub tampered: Vec<Tamper>,
    /// Steps whose skill is now served by another pack version or component than recorded.
    pub provenance: Vec<ProvenanceChange>,
}

/// A step of the trace that its run cannot have written.
#[derive(Debug, Clone, Serialize)]
pub struct Tamper {
    /// 1-based step.
    pub step: usize,
    /// Why.
    pub reason: String,
}

/// A step whose pack differs between the trace and now.
#[derive(Debug, Clone, Serialize)]
pub struct ProvenanceChange {
    /// 1-based step.
    pub step: usize,
    /// The skill called.
    pub skill: String,
    /// The pack the trace recorded.
    pub recorded: PackProvenance,
    /// The pack serving it now (none: no pack has the skill any more).
    pub now: Option<PackProvenance>,
}

/// Why a trace cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum RerunError {
    /// The trace is unreadable.
    #[error(transparent)]
    Trace(#[from] TraceError),
    /// Its task is unreadable.
    #[error(transparent)]
    Task(#[from] Diagnostic),
    /// Its robot could not be loaded in its world.
    #[error(transparent)]
    Robot(#[from] LoadError),
    /// Its world could not be read.
    #[error(transparent)]
    World(#[from] WorldError),
}

/// Replay the trace at `path`.
pub fn rerun(path: &Path) -> Result<RerunReport, RerunError> {
    let trace::CheckedTrace { events, seal, .. } = trace::read_checked(path, trace::chain::Chain::from_env())?;
    let Some(Event::Start { task_ref, scene, instruction, robot, seed, .. }) = events.first() else {
        unreachable!("trace::read checks the start event")
    };
    let task = super::resume::start_task(task_ref.as_deref(), scene, instruction)?;
    let robot = task.sim_robot(robot, *seed)?;
    let mut pending = None;
    let mut report = RerunReport {
        trace: path.display().to_string(),
        actions: 0,
        mismatches: Vec::new(),
        recorded_success: None,
        goal_met: None,
        same: true,
        seal,
        complete: matches!(events.last(), Some(Event::End { .. })),
        tampered: Vec::new(),
        provenance: Vec::new(),
    };
    // The replay's own memory: its detections are the boxes a later action may use.
    let mut memory = Memory::new(MemoryMode::Compact, false);
    let mut replies: BTreeMap<usize, &str> = BTreeMap::new();
    for event in &events {
        match event {
            Event::ModelOutput { step, text, .. } => {
                replies.insert(*step, text);
            }
            Event::Action { step, action: Some(action), .. } => {
                if let Some(why) = not_from_reply(&robot, action, replies.get(step).copied()) {
                    report.tampered.push(Tamper { step: *step, reason: why });
                }
                if let Event::Action { valid: true, pack, .. } = event {
                    note_provenance(&robot, *step, action, pack.as_ref(), &mut report);
                    pending = Some(action.clone());
                }
            }
            Event::Outcome { step, outcome, executed: true, .. } => {
                let Some(action) = pending.take() else { continue };
                let checked = super::dispatch::check(&robot, &action, &memory.candidates());
                if !checked.unsourced.is_empty() {
                    let why: Vec<String> =
                        checked.unsourced.iter().map(|v| format!("{}: {}", v.pointer, v.reason)).collect();
                    let reason = format!("{} was not run: {}", action.name, why.join("; "));
                    report.tampered.push(Tamper { step: *step, reason });
                    continue;
                }
                let done =
                    super::dispatch::dispatch(&robot, &action, &checked, None, None).expect("nobody to stop a replay");
                report.actions += 1;
                if &done.outcome != outcome {
                    report.mismatches.push(Mismatch {
                        step: *step,
                        recorded: outcome.clone(),
                        replayed: done.outcome.clone(),
                    });
                }
                let record = StepRecord {
                    step: *step,
                    reply: String::new(),
                    action: Some(action),
                    outcome: done.outcome,
                    executed: done.executed,
                    moved: done.moved,
                };
                memory.record(record);
            }
            Event::Outcome { .. } => pending = None,
            Event::End { summary } => report.recorded_success = summary.get("success").and_then(|v| v.as_bool()),
            _ => {}
        }
    }
    if !task.spec.goal.is_empty() {
        let met = goal::evaluate(&task.spec.goal, &robot.world_state()?).achieved();
        report.goal_met = Some(met);
        // A recorded success needs the goal now; a recorded failure may still have met it
        // (a run that stopped before taskFinish), so only compare when it succeeded.
        if report.recorded_success == Some(true) && !met {
            report.same = false;
        }
    }
    report.same &= report.mismatches.is_empty()
        && report.tampered.is_empty()
        && report.complete
        && !matches!(report.seal, Seal::Broken { .. });
    Ok(report)
}

/// Why `action` is not what the model output `reply` of its step parses to (`None`: it is).
/// A box argument is left to the box rule: the host may fill it in after parsing (the
/// `static-skills` ablation), and the replay refuses any box no detection returned.
fn not_from_reply(
    robot: &crate::robot::Robot,
    action: &crate::action::ParsedAction,
    reply: Option<&str>,
) -> Option<String> {
    let Some(reply) = reply else { return Some("an action without a model output".into()) };
    let parsed = match crate::action::parse(reply) {
        Ok(parsed) => parsed,
        Err(e) => return Some(format!("the model output does not parse to an action ({e})")),
    };
    let boxes: Vec<String> = robot.detection_sources(&action.name).into_iter().map(|s| s.field).collect();
    let without_boxes = |v: &serde_json::Value| match v.as_object() {
        Some(map) => serde_json::Value::Object(
            map.iter().filter(|(k, _)| !boxes.contains(k)).map(|(k, v)| (k.clone(), v.clone())).collect(),
        ),
        None => v.clone(),
    };
    if parsed.name != action.name || without_boxes(&parsed.arguments) != without_boxes(&action.arguments) {
        return Some(format!(
            "the action {} {} is not what its model output parses to ({} {})",
            action.name, action.arguments, parsed.name, parsed.arguments
        ));
    }
    None
}

fn note_provenance(
    robot: &crate::robot::Robot,
    step: usize,
    action: &crate::action::ParsedAction,
    recorded: Option<&PackProvenance>,
    report: &mut RerunReport,
) {
    let Some(recorded) = recorded else { return };
    let now = PackProvenance::of(robot, &action.name);
    if now.as_ref() != Some(recorded) {
        report.provenance.push(ProvenanceChange { step, skill: action.name.clone(), recorded: recorded.clone(), now });
    }
}
