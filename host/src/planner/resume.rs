//! `run --resume TRACE`: take up a run whose host died (or that was stopped) from its journal,
//! the trace it was writing. Steps with an outcome are not repeated: their records are rebuilt
//! into memory, and in the simulator (whose world died with the process) their executed
//! actions are re-run on a fresh world built from the `start` event, each checked to come out
//! as recorded. A real backend is never re-actuated: its world is the real one. An action with
//! an intent and no outcome (the host died during it, or the emergency stop cut it off) is
//! resolved before anything else moves: it is recorded as interrupted and the camera looks
//! again (the planner does both, [`super::Planner::resume`]).

use super::{Approval, EndReason, Observer, PlanError, Planner, dispatch};
use crate::action::ParsedAction;
use crate::annotation::Role;
use crate::catalog::Location;
use crate::diagnostic::Diagnostic;
use crate::memory::{Memory, MemoryMode, StepRecord};
use crate::outcome::{Cause, Outcome};
use crate::plan;
use crate::robot::Robot;
use crate::task::Task;
use crate::trace::{Event, PhaseTimes, TraceError, TraceWriter};
use std::collections::BTreeMap;
use std::path::Path;

/// The steps an action cut off costs a run: its own, and the host's look again.
const STEPS_PER_INTERRUPTION: usize = 2;

/// Why a journal cannot be taken up.
#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    /// Unreadable, edited, or not a journal that can go on.
    #[error(transparent)]
    Trace(#[from] TraceError),
    /// Its task is unreadable.
    #[error(transparent)]
    Task(#[from] Diagnostic),
    /// The run it records has ended in a way that leaves nothing to continue.
    #[error("{path}: the run already ended ({end}); there is nothing to resume")]
    Ended {
        /// The trace.
        path: String,
        /// How it ended.
        end: String,
    },
    /// A rebuilt step came out otherwise than recorded: the simulated world would not be the
    /// one the run had, so the run is not continued on it.
    #[error(
        "{path}: step {step} ({skill}) came out differently when the world was rebuilt \
         (recorded: {recorded}; now: {now}); the run cannot be continued on this world"
    )]
    Diverged {
        /// The trace.
        path: String,
        /// The step.
        step: usize,
        /// Its skill.
        skill: String,
        /// The recorded outcome, as JSON.
        recorded: String,
        /// The outcome now, as JSON.
        now: String,
    },
}

/// A journal opened to be continued: its writer (positioned after the last whole line) and
/// its events.
pub struct Journal {
    /// Where the trace continues.
    pub writer: TraceWriter,
    /// Every whole event it held.
    pub events: Vec<Event>,
    /// The trace's path, for messages.
    pub path: String,
}

/// The setup the journal's `start` event records.
#[derive(Debug, Clone)]
pub struct Setup {
    /// The task (its file, or the ad-hoc instruction in its scene).
    pub task: Task,
    /// Robot profile reference.
    pub robot: String,
    /// World seed.
    pub seed: u64,
    /// The model spec the run used.
    pub model: String,
    /// Memory mode.
    pub memory: MemoryMode,
    /// Derived attributes in memory.
    pub derived: bool,
    /// Step limit.
    pub max_steps: usize,
}

impl Journal {
    /// Open the journal at `path`; refused when it is edited, unchained, or records a run that
    /// finished (a run that was stopped, by the operator or the emergency stop, may go on).
    pub fn open(path: &Path) -> Result<Self, ResumeError> {
        let (writer, checked) = TraceWriter::append(path)?;
        let name = path.display().to_string();
        if let Some(Event::End { summary }) = checked.events.last() {
            let end: Option<EndReason> = summary.get("end").and_then(|e| serde_json::from_value(e.clone()).ok());
            if !matches!(end, Some(EndReason::Stopped | EndReason::EStopped)) {
                let end = summary.get("end").and_then(|e| e.as_str()).unwrap_or("unknown").to_string();
                return Err(ResumeError::Ended { path: name, end });
            }
        }
        Ok(Self { writer, events: checked.events, path: name })
    }

    /// The run's setup, from its `start` event.
    pub fn setup(&self) -> Result<Setup, ResumeError> {
        let Some(Event::Start { task_ref, scene, instruction, robot, seed, model, memory, derived, max_steps, .. }) =
            self.events.first()
        else {
            unreachable!("trace::check_text checks the start event")
        };
        let task = start_task(task_ref.as_deref(), scene, instruction)?;
        // Each resume that found an action cut off gave the run its steps back (see `take_up`).
        let interrupted = self.events.iter().filter(|e| matches!(e, Event::Resume { pending: Some(_), .. })).count();
        let added = interrupted * STEPS_PER_INTERRUPTION;
        Ok(Setup {
            task,
            robot: robot.clone(),
            seed: *seed,
            model: model.clone(),
            memory: *memory,
            derived: *derived,
            max_steps: *max_steps + added,
        })
    }
}

/// The task a `start` event names: its file, or the ad-hoc instruction in its scene.
pub fn start_task(task_ref: Option<&str>, scene: &str, instruction: &str) -> Result<Task, Diagnostic> {
    match task_ref {
        Some(reference) => Task::load_from(&Location::from_display(reference)),
        None => Task::adhoc(instruction, Location::from_display(scene)),
    }
}

/// What the journal's steps leave: the memory the next step is planned from.
#[derive(Debug)]
pub struct Rebuilt {
    /// Every step with an outcome, in order.
    pub memory: Memory,
    /// The highest step number the journal used.
    pub last_step: usize,
    /// Executed actions re-run on the simulated world.
    pub rebuilt: usize,
    /// The step whose action has an intent and no outcome, with that action and its reply.
    pub pending: Option<(usize, ParsedAction, String)>,
    /// The last executed detection call: what fresh perception repeats.
    pub detection: Option<ParsedAction>,
    /// The text of the last plan written, and how many were.
    pub plan: Option<String>,
    /// Plans written before.
    pub plans: usize,
}

/// Rebuild the journal's steps on `robot`: every record into memory and, when `simulate`, every
/// executed action re-run on its fresh simulated world (checked against the recorded outcome).
pub fn rebuild(
    robot: &Robot,
    journal: &Journal,
    memory: MemoryMode,
    derived: bool,
    simulate: bool,
) -> Result<Rebuilt, ResumeError> {
    let mut out = Rebuilt {
        memory: Memory::new(memory, derived),
        last_step: 0,
        rebuilt: 0,
        pending: None,
        detection: None,
        plan: None,
        plans: 0,
    };
    let mut replies: BTreeMap<usize, String> = BTreeMap::new();
    let mut actions: BTreeMap<usize, ParsedAction> = BTreeMap::new();
    let mut intent: Option<usize> = None;
    // Rebuilding is bookkeeping: the simulator's real-time motions take no time here.
    let realtime = if simulate { sim_realtime(robot, 0.0) } else { None };
    for event in &journal.events {
        match event {
            Event::Prompt { step, .. } => out.last_step = out.last_step.max(*step),
            Event::ModelOutput { step, text, .. } => {
                out.last_step = out.last_step.max(*step);
                replies.insert(*step, text.clone());
            }
            Event::Plan { text, .. } => {
                out.plan = Some(text.clone());
                out.plans += 1;
            }
            Event::Action { step, action, .. } => {
                out.last_step = out.last_step.max(*step);
                match action {
                    Some(action) => actions.insert(*step, action.clone()),
                    None => actions.remove(step),
                };
            }
            Event::Intent { step, .. } => intent = Some(*step),
            Event::Interrupted { .. } | Event::Resume { .. } | Event::Start { .. } | Event::End { .. } => {}
            Event::Outcome { step, outcome, executed, .. } => {
                if intent == Some(*step) {
                    intent = None;
                }
                let action = actions.get(step).cloned();
                let mut moved = crate::memory::Moved::default();
                if let (true, Some(action)) = (*executed, &action) {
                    if simulate {
                        let checked = dispatch::check(robot, action, &out.memory.candidates());
                        let done =
                            dispatch::dispatch(robot, action, &checked, None, None).expect("nobody stops a rebuild");
                        if &done.outcome != outcome {
                            if let Some(factor) = realtime {
                                sim_realtime(robot, factor);
                            }
                            return Err(ResumeError::Diverged {
                                path: journal.path.clone(),
                                step: *step,
                                skill: action.name.clone(),
                                recorded: serde_json::to_string(outcome).unwrap_or_default(),
                                now: serde_json::to_string(&done.outcome).unwrap_or_default(),
                            });
                        }
                        moved = done.moved;
                        out.rebuilt += 1;
                    }
                    if robot.role(&action.name) == Role::Detection && outcome.is_success() {
                        out.detection = Some(action.clone());
                    }
                }
                let reply = replies.get(step).cloned().unwrap_or_default();
                out.memory.record(StepRecord {
                    step: *step,
                    reply,
                    action,
                    outcome: outcome.clone(),
                    executed: *executed,
                    moved,
                });
            }
        }
    }
    if let Some(factor) = realtime {
        sim_realtime(robot, factor);
    }
    if let Some(step) = intent
        && let Some(action) = actions.get(&step)
    {
        out.pending = Some((step, action.clone(), replies.get(&step).cloned().unwrap_or_default()));
    }
    Ok(out)
}

/// Set the simulator's real-time factor to `factor`; the one it had (none: not the simulator).
fn sim_realtime(robot: &Robot, factor: f64) -> Option<f64> {
    let set = move |backend: &mut dyn crate::capability::backend::Backend| {
        let sim = backend.as_any_mut().downcast_mut::<crate::capability::sim::SimBackend>()?;
        Some(std::mem::replace(&mut sim.realtime, factor))
    };
    robot.with_backend(set).ok().flatten()
}

/// What the host writes as the reply of the step it adds after a resume: the last detection
/// again, so the next motion is planned on what the camera sees now.
pub fn perception_reply(after: usize, interrupted: &str, detection: &ParsedAction) -> String {
    let call = crate::action::write_call(&detection.name, &detection.arguments, None);
    format!(
        "The host stopped while step {after}'s {interrupted} ran: looking again before anything moves.\n\
         [action]{call}[/action]"
    )
}

/// What taking a journal up leaves: its memory, the next step, and how the run ends at once
/// when it does.
pub(super) type TakenUp = (Memory, usize, Option<(EndReason, String)>);

impl Planner<'_> {
    /// The resumed run's first steps: the `resume` event, the interrupted action's outcome,
    /// fresh perception. Returns its memory and the next step, or why the run ends at once.
    pub(super) fn take_up(&mut self, rebuilt: Rebuilt, observer: &mut dyn Observer) -> Result<TakenUp, PlanError> {
        let Rebuilt { mut memory, last_step, rebuilt: count, pending, detection, plan: plan_text, plans } = rebuilt;
        let skills = self.robot.skill_names();
        self.plans_written = plans;
        self.plan = plan_text.and_then(|t| plan::Plan::parse(&t, &skills));
        if let Some(plan) = &mut self.plan {
            for record in memory.records() {
                plan.tick(record);
            }
        }
        self.emit(
            observer,
            Event::Resume { after_step: last_step, rebuilt: count, pending: pending.as_ref().map(|p| p.0) },
        )?;
        let mut next = last_step + 1;
        // Cut between the finishing step's outcome and the `end`: the run had finished.
        let finished = memory.records().last().is_some_and(|r| {
            r.executed && r.outcome.is_success() && r.skill().is_some_and(|s| self.robot.role(s) == Role::Finish)
        });
        if finished && pending.is_none() {
            let detail = "the journal's run had finished; only its end was missing".to_string();
            return Ok((memory, next, Some((EndReason::Finished, detail))));
        }
        let Some((step, action, reply)) = pending else { return Ok((memory, next, None)) };
        // Neither the cut-off step nor the one the host adds to look again is the model's doing:
        // the limit grows by both (the journal's setup counts them the same way,
        // [`Journal::setup`]), so a host that dies often does not use up the model's steps.
        self.options.max_steps += STEPS_PER_INTERRUPTION;
        let why = format!(
            "{} was cut off before it finished (the host stopped while it ran); what it did is not known. \
             Look again before the next motion.",
            action.name
        );
        let outcome = Outcome::host_failure(&action.name, Cause::Interrupted, why);
        self.emit_synced(
            observer,
            Event::Outcome { step, outcome: outcome.clone(), executed: false, times: PhaseTimes::default() },
        )?;
        memory.record(StepRecord {
            step,
            reply,
            action: Some(action.clone()),
            outcome,
            executed: false,
            moved: Default::default(),
        });
        if let Some(detection) = detection {
            let step = next;
            next += 1;
            let text = perception_reply(step - 1, &action.name, &detection);
            let output = Event::ModelOutput {
                step,
                text: text.clone(),
                tokens: None,
                prefill_ms: 0.0,
                decode_ms: 0.0,
                constraint: None,
            };
            self.emit(observer, output)?;
            let checked = dispatch::check(self.robot, &detection, &memory.candidates());
            self.emit(observer, dispatch::action_event(self.robot, step, &detection, &checked))?;
            let done = dispatch::dispatch(self.robot, &detection, &checked, None, None).expect("no approver to stop");
            let times = PhaseTimes { skill_ms: done.skill_ms.unwrap_or_default(), ..Default::default() };
            self.emit(
                observer,
                Event::Outcome { step, outcome: done.outcome.clone(), executed: done.executed, times },
            )?;
            memory.record(StepRecord {
                step,
                reply: text,
                action: Some(detection),
                outcome: done.outcome,
                executed: done.executed,
                moved: done.moved,
            });
        }
        if self.options.approve && observer.resolve_interrupted(&action) == Approval::Stop {
            return Ok((memory, next, Some((EndReason::Stopped, "stopped by the operator".into()))));
        }
        Ok((memory, next, None))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_perception_reply_parses_to_the_detection() {
        let detection = ParsedAction {
            name: "2dDetection".into(),
            arguments: serde_json::json!({"object": "block"}),
            dialect: crate::action::Dialect::Native,
            repairs: Vec::new(),
        };
        let parsed = crate::action::parse(&perception_reply(3, "pick", &detection)).unwrap();
        assert_eq!((parsed.name.as_str(), &parsed.arguments), ("2dDetection", &detection.arguments));
    }
}
