//! `lightplanner replay TRACE`: re-execute a trace's actions in a fresh simulator built from
//! its `start` event, and say whether every outcome — and the goal verdict — came out the same.
//! The model is not involved: this checks the world and the skills, not the planner.

use crate::catalog::Location;
use crate::diagnostic::Diagnostic;
use crate::goal;
use crate::outcome::Outcome;
use crate::robot::{LoadError, WorldError};
use crate::task::Task;
use crate::trace::{self, Event, PackProvenance, TraceError};
use serde::Serialize;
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
    /// Every outcome equal and the goal verdict unchanged.
    pub same: bool,
    /// Steps whose skill is now served by another pack version or component than recorded.
    pub provenance: Vec<ProvenanceChange>,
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
    let events = trace::read(path)?;
    let Some(Event::Start { task_ref, scene, instruction, robot, seed, .. }) = events.first() else {
        unreachable!("trace::read checks the start event")
    };
    let task = match task_ref {
        Some(reference) => Task::load_from(&Location::from_display(reference))?,
        None => Task::adhoc(instruction, Location::from_display(scene))?,
    };
    let robot = task.sim_robot(robot, *seed)?;
    let mut pending = None;
    let mut report = RerunReport {
        trace: path.display().to_string(),
        actions: 0,
        mismatches: Vec::new(),
        recorded_success: None,
        goal_met: None,
        same: true,
        provenance: Vec::new(),
    };
    for event in &events {
        match event {
            Event::Action { step, action: Some(action), valid: true, pack, .. } => {
                if let Some(recorded) = pack {
                    let now = PackProvenance::of(&robot, &action.name);
                    if now.as_ref() != Some(recorded) {
                        report.provenance.push(ProvenanceChange {
                            step: *step,
                            skill: action.name.clone(),
                            recorded: recorded.clone(),
                            now,
                        });
                    }
                }
                pending = Some(action.clone());
            }
            Event::Outcome { step, outcome, executed: true, .. } => {
                let Some(action) = pending.take() else { continue };
                let replayed = robot
                    .call(&action.name, &action.arguments)
                    .unwrap_or_else(|e| Outcome::host_failure(&action.name, crate::Cause::InvalidArgs, e.to_string()));
                report.actions += 1;
                if &replayed != outcome {
                    report.mismatches.push(Mismatch { step: *step, recorded: outcome.clone(), replayed });
                }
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
    report.same &= report.mismatches.is_empty();
    Ok(report)
}
