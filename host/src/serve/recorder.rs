//! The observer of a served run: everything the run emits goes into its task record, the
//! camera picture of each detection is kept for the frames endpoint, a motion is put to the API
//! when the task asks for approval, and reloaded packs are swapped in between steps.

use super::{Shared, approval};
use crate::capability::sim;
use crate::planner::Observer;
use crate::robot::Robot;
use crate::trace::Event;
use serde_json::json;
use std::sync::atomic::Ordering;

/// Forwards a run's output into its task record, keeps the camera picture of each detection,
/// puts motions to the API when the task asks for approval, and swaps in reloaded packs
/// between steps.
pub(super) struct Recorder<'a> {
    shared: &'a Shared,
    id: u64,
    robot: &'a Robot,
    /// The pack generation the run's robot has.
    generation: u64,
    /// The step being run (the one an approval is about).
    step: usize,
}

impl<'a> Recorder<'a> {
    /// The recorder of task `id`, run on `robot`, whose packs are of `generation`.
    pub(super) fn new(shared: &'a Shared, id: u64, robot: &'a Robot, generation: u64) -> Self {
        Self { shared, id, robot, generation, step: 0 }
    }

    /// The simulator's picture after a detection, with the boxes it returned drawn.
    fn keep_frame(&self, step: usize, outcome: &crate::outcome::Outcome) {
        if self.robot.role(&outcome.skill) != crate::annotation::Role::Detection || !outcome.is_success() {
            return;
        }
        let detections = outcome.result.as_ref().map(sim::detections_in).unwrap_or_default();
        let boxes = detections.len();
        if let Ok(Some(png)) = self.robot.with_backend(move |b| sim::render(b, &detections)) {
            self.shared.keep_frame(self.id, step, png.into());
            self.shared.push(self.id, json!({"type": "frame", "step": step, "boxes": boxes}));
        }
    }
}

impl Observer for Recorder<'_> {
    fn token(&mut self, text: &str) {
        self.shared.push(self.id, json!({"type": "token", "text": text}));
    }

    fn event(&mut self, event: &Event) {
        self.shared.push(self.id, json!({"type": "event", "event": event}));
        match event {
            Event::Prompt { step, .. } => self.step = *step,
            Event::Intent { .. } => self.shared.in_motion.store(true, Ordering::SeqCst),
            Event::Interrupted { .. } => self.shared.in_motion.store(false, Ordering::SeqCst),
            Event::Outcome { step, outcome, executed, times } => {
                self.shared.in_motion.store(false, Ordering::SeqCst);
                let counters = &self.shared.counters;
                counters.steps.fetch_add(1, Ordering::Relaxed);
                if !executed {
                    counters.refusals.fetch_add(1, Ordering::Relaxed);
                }
                let total_ms = times.prefill_ms + times.decode_ms + times.parse_ms + times.validate_ms + times.skill_ms;
                counters.step_us.fetch_add((total_ms * 1000.0) as u64, Ordering::Relaxed);
                self.keep_frame(*step, outcome);
            }
            _ => {}
        }
    }

    fn approve(&mut self, action: &crate::action::ParsedAction) -> crate::planner::Approval {
        let timeout = approval::APPROVAL_TIMEOUT;
        self.shared.push(
            self.id,
            json!({"type": "approval", "step": self.step, "action": action, "timeout_s": timeout.as_secs()}),
        );
        let answer = self.shared.approvals.ask(self.id, self.step, timeout, || self.shared.stopping());
        let said = match answer {
            crate::planner::Approval::Yes => "yes",
            crate::planner::Approval::No => "no",
            crate::planner::Approval::Stop => "stop",
        };
        self.shared.push(self.id, json!({"type": "approved", "step": self.step, "answer": said}));
        answer
    }

    fn should_stop(&self) -> bool {
        self.shared.stopping()
    }

    fn before_step(&mut self, robot: &Robot) {
        if let Some(packs) = self.shared.packs.refresh(robot, &mut self.generation) {
            self.shared.push(self.id, json!({"type": "reload", "generation": self.generation, "packs": packs}));
        }
    }
}
