//! `scripted`: the simulator's oracle as a model. It writes the same reply format a real model
//! must (three reasoning lines, one `[action]`, laid out as the step grammar spells it), so the
//! whole planner path — parse, validate,
//! dispatch, memory, trace — is exercised without any weights.

use super::{Model, ModelError, Reply, Request};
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

impl Model for ScriptedModel<'_> {
    fn spec(&self) -> String {
        "scripted".into()
    }

    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        let started = std::time::Instant::now();
        let action = match oracle::next_action(self.task, request.history, self.truth.as_ref()) {
            Ok(Decision::Act(action)) => action,
            Ok(Decision::Done) => return Err(ModelError::GaveUp("the reference plan is complete".into())),
            Err(stuck) => return Err(ModelError::GaveUp(stuck.to_string())),
        };
        let feedback = match request.history.last() {
            None => "nothing has been done yet.".to_string(),
            Some(turn) if turn.outcome.is_success() => format!("{} succeeded.", turn.skill().unwrap_or("the step")),
            Some(turn) => format!(
                "{} failed ({}); try again.",
                turn.skill().unwrap_or("the step"),
                turn.outcome.feedback.as_deref().unwrap_or("no feedback")
            ),
        };
        let step = &self.task.spec.plan[action.step];
        let goal = format!("plan step {} of {} is {}.", action.step + 1, self.task.spec.plan.len(), step.skill);
        let parameters = match action.args.get("box") {
            Some(b) => format!("the box {b} is the target's box in the latest detection."),
            None => "no box needed.".to_string(),
        };
        let schema = request
            .tools
            .iter()
            .filter_map(|t| t.get("function"))
            .find(|f| f.get("name").and_then(|n| n.as_str()) == Some(action.skill.as_str()))
            .and_then(|f| f.get("parameters"));
        let call = crate::action::write_call(&action.skill, &action.args, schema);
        let text = format!("Feedback: {feedback}\nGoal: {goal}\nParameters: {parameters}\n[action]{call}[/action]");
        on_token(&text);
        Ok(Reply { text, decode_ms: started.elapsed().as_secs_f64() * 1e3, ..Default::default() })
    }
}
