//! The planner loop end to end: the scripted and replay models on every shipped task,
//! malformed model output ending in feedback and recovery, memory bounds, traces and their
//! replay, and the OpenAI-compatible backend against an in-process mock server.

pub(crate) mod grammar;
mod loop_;
mod memory;
pub(crate) mod openai;
mod plan;

pub use crate::support::repo_root;
use lightplanner::Robot;
use lightplanner::memory::MemoryMode;
use lightplanner::model::chat::ChatTemplate;
use lightplanner::model::{Model, ModelError, Reply, Request};
use lightplanner::planner::{Observer, Planner, RunOptions, Summary};
use lightplanner::task::Task;
use lightplanner::trace::{Event, TraceWriter};
use std::path::Path;

/// Options as `lightplanner run` defaults them, with `memory` and at least 20 steps.
pub fn options(task: &Task, memory: MemoryMode) -> RunOptions {
    RunOptions {
        max_steps: task.spec.horizon.max(20),
        memory,
        ..RunOptions::defaults(task, ChatTemplate::chatml(), 0, "ur3-tabletop")
    }
}

/// Records every event, to inspect prompts and outcomes.
#[derive(Default)]
pub struct Recorder {
    pub events: Vec<Event>,
}

impl Observer for Recorder {
    fn event(&mut self, event: &Event) {
        self.events.push(event.clone());
    }
}

impl Recorder {
    /// The memory text of the prompt at `step`.
    pub fn memory_at(&self, step: usize) -> String {
        self.events
            .iter()
            .find_map(|e| match e {
                Event::Prompt { step: s, memory, .. } if *s == step => Some(memory.clone()),
                _ => None,
            })
            .unwrap_or_else(|| panic!("no prompt at step {step}"))
    }
}

/// A model that says fixed things, then follows with `then` (if any) for the rest.
pub struct Canned {
    pub replies: Vec<String>,
    pub next: usize,
}

impl Canned {
    pub fn new(replies: &[&str]) -> Self {
        Self { replies: replies.iter().map(|s| s.to_string()).collect(), next: 0 }
    }
}

impl Model for Canned {
    fn spec(&self) -> String {
        "canned".into()
    }
    fn generate(&mut self, _request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        let Some(text) = self.replies.get(self.next).cloned() else {
            return Err(ModelError::GaveUp("no more canned replies".into()));
        };
        self.next += 1;
        on_token(&text);
        Ok(Reply { text, ..Default::default() })
    }
}

/// Run `task` with `model` at seed 0, optionally tracing to `trace`.
pub fn run_with(
    task: &Task,
    model: &mut dyn Model,
    memory: MemoryMode,
    trace: Option<&Path>,
) -> (Summary, Recorder, Robot) {
    let robot = task.sim_robot("ur3-tabletop", 0).expect("robot loads");
    let writer = trace.map(|p| TraceWriter::create(p).expect("trace file"));
    let mut recorder = Recorder::default();
    let summary = Planner::new(&robot, task, options(task, memory), writer).run(model, &mut recorder).expect("run");
    (summary, recorder, robot)
}

/// `[action]` text for a call.
pub fn action(name: &str, args: serde_json::Value) -> String {
    format!(
        "Feedback: ok.\nGoal: next.\nParameters: checked.\n[action]{}[/action]",
        serde_json::json!({"name": name, "arguments": args})
    )
}
