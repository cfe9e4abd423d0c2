//! `scripted`: the simulator's oracle as a model. It writes the same reply format a real model
//! must (three reasoning lines by [`crate::reasoning`], true of what the planner observes, and
//! one `[action]` laid out as the step grammar spells it), so the whole planner path — parse,
//! validate, dispatch, memory, trace — is exercised without any weights, and its transcripts
//! are the worked examples of the bank.

use super::{Model, ModelError, Reply, Request};
use crate::action::{Dialect, ParsedAction};
use crate::memory::{Memory, MemoryMode};
use crate::oracle::{self, Decision, GroundTruth};
use crate::task::Task;

/// The oracle behind the [`Model`] trait.
pub struct ScriptedModel<'a> {
    task: &'a Task,
    truth: Box<dyn GroundTruth + 'a>,
}

impl<'a> ScriptedModel<'a> {
    /// Script `task`, telling boxes apart with `truth`.
    pub fn new(task: &'a Task, truth: Box<dyn GroundTruth + 'a>) -> Self {
        Self { task, truth }
    }
}

impl ScriptedModel<'_> {
    /// The reference plan as a plan the model writes (the oracle knows it; the worked examples
    /// of the bank never show it): each step's skill and its object in words.
    fn plan(&self) -> crate::plan::Plan {
        let words = |id: &str| id.replace('_', " ");
        let subgoals = self
            .task
            .spec
            .plan
            .iter()
            .map(|step| {
                let phrase = step
                    .object
                    .clone()
                    .or_else(|| step.target.as_deref().map(words))
                    .or_else(|| step.site.clone())
                    .unwrap_or_default();
                crate::plan::Subgoal { skill: step.skill.clone(), phrase, done: false }
            })
            .collect();
        crate::plan::Plan { subgoals }
    }
}

impl Model for ScriptedModel<'_> {
    fn spec(&self) -> String {
        "scripted".into()
    }

    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        let started = std::time::Instant::now();
        if request.purpose == super::Purpose::Plan {
            let text = self.plan().text();
            on_token(&text);
            return Ok(Reply { text, decode_ms: started.elapsed().as_secs_f64() * 1e3, ..Default::default() });
        }
        let action = match oracle::next_action(self.task, request.history, self.truth.as_ref()) {
            Ok(Decision::Act(action)) => action,
            Ok(Decision::Done) => return Err(ModelError::GaveUp("the reference plan is complete".into())),
            Err(stuck) => return Err(ModelError::GaveUp(stuck.to_string())),
        };
        let mut memory = Memory::new(MemoryMode::Compact, true);
        for record in request.history {
            memory.record(record.clone());
        }
        let parsed = ParsedAction {
            name: action.skill.clone(),
            arguments: action.args.clone(),
            dialect: Dialect::Native,
            repairs: Vec::new(),
        };
        let instruction = &self.task.spec.instruction;
        let lines = crate::reasoning::write(instruction, request.history, &memory.candidates(), &parsed);
        let schema = request
            .tools
            .iter()
            .filter_map(|t| t.get("function"))
            .find(|f| f.get("name").and_then(|n| n.as_str()) == Some(action.skill.as_str()))
            .and_then(|f| f.get("parameters"));
        let call = crate::action::write_call(&action.skill, &action.args, schema);
        let text = format!("{}\n[action]{call}[/action]", lines.text());
        on_token(&text);
        Ok(Reply { text, decode_ms: started.elapsed().as_secs_f64() * 1e3, ..Default::default() })
    }
}
