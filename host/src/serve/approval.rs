//! Approval over the API: a task submitted with `"approve": true` puts each motion to whoever
//! watches it. The worker posts the question (an `approval` item on the task's stream) and waits
//! for `POST /tasks/{id}/approve {"accept": true|false}`, a stop request, or the timeout, after
//! which the action is declined: a robot never moves on a question nobody answered.

use crate::planner::Approval;
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

/// How long a question waits for its answer before the action is declined.
pub const APPROVAL_TIMEOUT: Duration = Duration::from_secs(120);

/// The one open question (the worker runs one task at a time).
#[derive(Debug, Default)]
pub struct Approvals {
    open: Mutex<Option<Question>>,
    answered: Condvar,
}

#[derive(Debug)]
struct Question {
    task: u64,
    step: usize,
    answer: Option<Approval>,
}

/// Why an answer was not taken.
#[derive(Debug, thiserror::Error)]
#[error("task {0} has no action waiting for approval")]
pub struct NothingToApprove(pub u64);

impl Approvals {
    /// Ask about task `task`'s action at `step` and wait for the answer; `stopped` is polled
    /// (a stop request answers `Stop`). Declined after `timeout`.
    pub fn ask(&self, task: u64, step: usize, timeout: Duration, stopped: impl Fn() -> bool) -> Approval {
        let mut open = self.open.lock().unwrap_or_else(|e| e.into_inner());
        *open = Some(Question { task, step, answer: None });
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(answer) = open.as_ref().and_then(|q| q.answer) {
                *open = None;
                return answer;
            }
            if stopped() {
                *open = None;
                return Approval::Stop;
            }
            let now = Instant::now();
            if now >= deadline {
                *open = None;
                return Approval::No;
            }
            let wait = (deadline - now).min(Duration::from_millis(100));
            open = self.answered.wait_timeout(open, wait).unwrap_or_else(|e| e.into_inner()).0;
        }
    }

    /// Answer task `task`'s open question; the step it was about.
    pub fn answer(&self, task: u64, accept: bool) -> Result<usize, NothingToApprove> {
        let mut open = self.open.lock().unwrap_or_else(|e| e.into_inner());
        let question = open.as_mut().filter(|q| q.task == task && q.answer.is_none()).ok_or(NothingToApprove(task))?;
        question.answer = Some(if accept { Approval::Yes } else { Approval::No });
        let step = question.step;
        drop(open);
        self.answered.notify_all();
        Ok(step)
    }
}
