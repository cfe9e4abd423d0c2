//! The one controller of the robot behind `lightplanner mcp`: every `tools/call` of every
//! client lands here, one at a time, and goes through [`crate::dispatch`] exactly as a planner
//! call does (schema, box references against the detections made so far, approval for a
//! motion, then grants, feasibility and the safety envelope in [`Robot::call`]). A motion also
//! takes the robot's [`ControlLock`], so a planner task running in `serve` excludes it.

use crate::action::{Dialect, ParsedAction};
use crate::memory::{Memory, MemoryMode, Moved, StepRecord};
use crate::outcome::{Cause, Outcome};
use crate::planner::dispatch::{self, Approval, Approver};
use crate::robot::Robot;
use crate::robot::control::ControlLock;
use crate::serve::packs::PackRegistry;
use serde::Serialize;
use serde_json::Value;
use std::sync::{Arc, Mutex};

/// Who says yes or no to a motion (`--approve`): the operator at the server's terminal.
pub type Operator = Box<dyn FnMut(&ParsedAction) -> Approval + Send>;

/// What a client's call came to.
#[derive(Debug, Clone, Serialize)]
pub struct CallReport {
    /// The skill's outcome, or why the host refused the call (status, feedback, result, cause,
    /// violations).
    #[serde(flatten)]
    pub outcome: Outcome,
    /// Whether a skill ran; `false`: refused before anything moved.
    pub executed: bool,
}

/// Calls a session remembers (their detections are the boxes later calls may copy).
const REMEMBERED_CALLS: usize = 512;

/// The calls so far (their detections are the boxes a later call may use) and the operator.
struct Session {
    memory: Memory,
    /// Calls made, the number of the next one's record.
    calls: usize,
    operator: Option<Operator>,
    /// The pack generation the robot has.
    generation: u64,
}

/// The robot, its packs kept current from disk, and the session of calls.
pub struct Controller {
    robot: Robot,
    registry: Arc<PackRegistry>,
    lock: ControlLock,
    session: Mutex<Session>,
    changed: tokio::sync::watch::Sender<u64>,
}

impl Controller {
    /// A controller of `robot`, whose packs `registry` keeps (generation `generation`), asking
    /// `operator` before each motion when one is given.
    pub fn new(
        robot: Robot,
        registry: Arc<PackRegistry>,
        generation: u64,
        lock: ControlLock,
        operator: Option<Operator>,
    ) -> Self {
        let memory = Memory::new(MemoryMode::Compact, false);
        Self {
            robot,
            registry,
            lock,
            session: Mutex::new(Session { memory, calls: 0, operator, generation }),
            changed: tokio::sync::watch::channel(generation).0,
        }
    }

    /// The robot.
    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// Wakes when the tool list changes (a pack reload).
    pub fn subscribe(&self) -> tokio::sync::watch::Receiver<u64> {
        self.changed.subscribe()
    }

    /// Take a pack reload into the robot; whether the tool list changed. Called by the watcher
    /// between calls and before each call, so a call always runs on the packs now on disk.
    pub fn refresh(&self) -> bool {
        let mut session = self.session.lock().unwrap_or_else(|e| e.into_inner());
        self.refresh_locked(&mut session)
    }

    fn refresh_locked(&self, session: &mut Session) -> bool {
        let Some(packs) = self.registry.refresh(&self.robot, &mut session.generation) else { return false };
        tracing::info!(generation = session.generation, packs = ?packs, "packs reloaded; telling clients");
        let _ = self.changed.send(session.generation);
        true
    }

    /// Call `skill` with `arguments`; `None` when the robot has no such skill (a protocol
    /// error, not a tool error).
    pub fn call(&self, skill: &str, arguments: Value) -> Option<CallReport> {
        let mut session = self.session.lock().unwrap_or_else(|e| e.into_inner());
        self.refresh_locked(&mut session);
        self.robot.pack_of(skill)?;
        let action = ParsedAction { name: skill.to_string(), arguments, dialect: Dialect::Native, repairs: Vec::new() };
        let checked = dispatch::check(&self.robot, &action, &session.memory.candidates());
        let moves = self.robot.role(skill).moves();
        let held = if checked.valid() && moves {
            match self.lock.try_hold() {
                Ok(Some(held)) => Some(held),
                Ok(None) => {
                    let why = format!(
                        "The robot is busy: {} controls it. Nothing moved; call again when that task has ended.",
                        self.lock.holder()
                    );
                    return Some(self.refuse(&mut session, action, why));
                }
                Err(e) => {
                    let why = format!("The robot's control lock cannot be taken ({e}). Nothing moved.");
                    return Some(self.refuse(&mut session, action, why));
                }
            }
        } else {
            None
        };
        let Session { operator, .. } = &mut *session;
        let mut ask = |a: &ParsedAction| operator.as_mut().map_or(Approval::Yes, |o| o(a));
        let approver: Option<Approver<'_>> = Some(&mut ask);
        let done = dispatch::dispatch(&self.robot, &action, &checked, approver, None);
        drop(held);
        let (outcome, executed, moved) = match done {
            Some(done) => (done.outcome, done.executed, done.moved),
            None => {
                let why = "The operator stopped this call. Nothing moved.";
                (Outcome::host_failure(skill, Cause::Denied, why), false, Moved::default())
            }
        };
        Some(self.record(&mut session, action, outcome, executed, moved))
    }

    /// Refuse `action` before anything runs, with `why`, and keep it in the session.
    fn refuse(&self, session: &mut Session, action: ParsedAction, why: String) -> CallReport {
        let outcome = Outcome::host_failure(&action.name, Cause::Denied, why);
        self.record(session, action, outcome, false, Moved::default())
    }

    /// Keep the call in the session: its detections are the boxes later calls may use, and
    /// what the call `moved` tells the box rule which of them no longer hold.
    fn record(
        &self,
        session: &mut Session,
        action: ParsedAction,
        outcome: Outcome,
        executed: bool,
        moved: Moved,
    ) -> CallReport {
        session.calls += 1;
        let step = session.calls;
        let report = CallReport { outcome: outcome.clone(), executed };
        session.memory.record(StepRecord {
            step,
            reply: String::new(),
            action: Some(action),
            outcome,
            executed,
            moved,
        });
        session.memory.forget_oldest(REMEMBERED_CALLS);
        report
    }

    /// The latest successful detection's boxes, as the camera picture draws them.
    pub fn latest_detections(&self) -> Vec<lightplanner_sim::Detection> {
        let session = self.session.lock().unwrap_or_else(|e| e.into_inner());
        let latest = session.memory.records().iter().rev().find_map(|r| {
            let found = r.outcome.result.as_ref().map(crate::capability::sim::detections_in).unwrap_or_default();
            (r.outcome.is_success() && !found.is_empty()).then_some(found)
        });
        latest.unwrap_or_default()
    }
}
