//! A plan written first (`--plan on`): before its first action the model writes the task's
//! subgoals as a numbered list, one skill and an object phrase a line, under a grammar that
//! allows only the robot's skill names and ends with the finishing skill:
//!
//! ```text
//! Plan:
//! 1. 2dDetection block
//! 2. pick largest block
//! 3. taskFinish
//! ```
//!
//! Memory then shows the list with the subgoals done so far. A subgoal is ticked when a call of
//! its skill succeeds on an object its phrase names by the label-word rule of the box check
//! (the phrase's content words, less the words that say how the object is chosen, all among the
//! call's object words: "largest block" names the "yellow block"). A long task stays on course
//! with the list before it; when a failure leaves the plan wrong, the model starts its Feedback
//! line with `replan` and writes a new one before the next step.

use crate::memory::StepRecord;
use serde_json::Value;
use std::collections::BTreeSet;
use std::fmt::Write;

/// Most subgoals a plan may list (the longest shipped task has 12 actions).
pub const MAX_SUBGOALS: usize = 14;
/// Most plans one run writes (the first and its re-plans).
pub const MAX_PLANS: usize = 3;
/// Tokens an object phrase may take.
const PHRASE_TOKENS: usize = 16;

/// One subgoal: a skill and the object phrase it acts on ("pick", "largest block").
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Subgoal {
    /// The skill.
    pub skill: String,
    /// How the plan names its object (empty for a skill without one).
    pub phrase: String,
    /// A call of the skill succeeded on an object the phrase names.
    pub done: bool,
}

/// The model's plan for the task, with what is done of it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Plan {
    /// The subgoals in order.
    pub subgoals: Vec<Subgoal>,
}

/// What the model is told when it must write the plan (it ends the memory text of the plan
/// request, after the same `Task goal:` the steps show, so the prompt prefix stays shared).
pub const REQUEST: &str = "\
Before the first action, write the plan: the subgoals in order, one per line as \"N. <function \
name> <object>\" (the object in words, as the task names it: \"pick largest block\"), the last \
line the function that finishes the task.";

/// The Lark grammar of a plan: only the robot's skill names, at most [`MAX_SUBGOALS`] lines,
/// the last one `finish` (the skill with the finish role), after which the reply ends.
pub fn grammar(skills: &[String], finish: &str) -> String {
    let names: Vec<String> =
        skills.iter().filter(|s| s.as_str() != finish).map(|s| Value::from(s.as_str()).to_string()).collect();
    let skill = if names.is_empty() { Value::from(finish).to_string() } else { names.join(" | ") };
    format!(
        "start: \"Plan:\\n\" item{{0,{}}} number \". \" {finish}\n\
         item: number \". \" skill phrase \"\\n\"\n\
         number: /[1-9][0-9]?/\n\
         skill: {skill}\n\
         phrase: (\" \" words)?\n\
         words[max_tokens={PHRASE_TOKENS}]: /[a-z0-9][a-z0-9 '-]*/\n",
        MAX_SUBGOALS - 1,
        finish = Value::from(finish),
    )
}

impl Plan {
    /// The plan in a reply: its numbered lines whose first word is one of `skills`; `None`
    /// when there is none.
    pub fn parse(text: &str, skills: &[String]) -> Option<Plan> {
        let subgoals: Vec<Subgoal> = text
            .lines()
            .filter_map(|line| {
                let (number, rest) = line.trim().split_once(". ")?;
                number.chars().all(|c| c.is_ascii_digit()).then_some(())?;
                let mut words = rest.trim().splitn(2, ' ');
                let skill = words.next()?;
                skills.iter().any(|s| s == skill).then_some(())?;
                let phrase = words.next().unwrap_or("").trim().to_string();
                Some(Subgoal { skill: skill.to_string(), phrase, done: false })
            })
            .take(MAX_SUBGOALS)
            .collect();
        (!subgoals.is_empty()).then_some(Plan { subgoals })
    }

    /// Tick the first open subgoal `record` achieves: a call that ran and succeeded, of the
    /// subgoal's skill, on an object its phrase names. Returns its index.
    pub fn tick(&mut self, record: &StepRecord) -> Option<usize> {
        if !record.executed || !record.outcome.is_success() {
            return None;
        }
        let action = record.action.as_ref()?;
        let objects = object_words(&action.arguments);
        let index =
            self.subgoals.iter().position(|s| !s.done && s.skill == action.name && names(&s.phrase, &objects))?;
        self.subgoals[index].done = true;
        Some(index)
    }

    /// Whether every subgoal is done.
    pub fn complete(&self) -> bool {
        self.subgoals.iter().all(|s| s.done)
    }

    /// The plan as memory shows it: each subgoal with its mark, the next one named.
    pub fn render(&self) -> String {
        let mut out = String::from("Plan ([x] done):\n");
        let next = self.subgoals.iter().position(|s| !s.done);
        for (i, s) in self.subgoals.iter().enumerate() {
            let mark = if s.done { "[x]" } else { "[ ]" };
            let phrase = if s.phrase.is_empty() { String::new() } else { format!(" {}", s.phrase) };
            let arrow = if Some(i) == next { "  <- next" } else { "" };
            let _ = writeln!(out, "{}. {mark} {}{phrase}{arrow}", i + 1, s.skill);
        }
        out.push_str(
            "If the plan no longer fits what happened, start the Feedback line with \"replan\" and a new plan is written.\n",
        );
        out
    }

    /// The plan as the model would write it (the scripted model's plan, a trace's summary).
    pub fn text(&self) -> String {
        let mut out = String::from("Plan:\n");
        for (i, s) in self.subgoals.iter().enumerate() {
            let phrase = if s.phrase.is_empty() { String::new() } else { format!(" {}", s.phrase) };
            let _ = writeln!(out, "{}. {}{phrase}", i + 1, s.skill);
        }
        out.pop();
        out
    }
}

/// Whether the reply asks for a new plan: its Feedback line starts with "replan".
pub fn asks_to_replan(reply: &str) -> bool {
    reply
        .lines()
        .find_map(|l| l.trim().strip_prefix("Feedback:"))
        .is_some_and(|rest| rest.trim_start().to_lowercase().starts_with("replan"))
}

/// The words of a call's string arguments (its object labels, its detection query), singular.
fn object_words(arguments: &Value) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    if let Some(map) = arguments.as_object() {
        for value in map.values().filter_map(Value::as_str) {
            out.extend(lightplanner_sim::perception::query_words(value));
        }
    }
    out
}

/// The label-word rule: every content word of `phrase` (less the words that say how the
/// object is chosen, and small words) is one of the call's object words.
fn names(phrase: &str, objects: &BTreeSet<String>) -> bool {
    crate::examples::content_words(phrase).iter().all(|w| objects.contains(w))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::outcome::{Outcome, Status};
    use serde_json::json;

    fn skills() -> Vec<String> {
        ["2dDetection", "pick", "put", "taskFinish"].map(String::from).to_vec()
    }

    fn ran(skill: &str, args: Value, ok: bool) -> StepRecord {
        let status = if ok { Status::Success } else { Status::Failed };
        let outcome =
            Outcome { skill: skill.into(), status, result: None, feedback: None, cause: None, violations: Vec::new() };
        StepRecord::call(1, skill, args, outcome)
    }

    #[test]
    fn a_plan_parses_from_its_numbered_lines_and_only_known_skills() {
        let plan =
            Plan::parse("Plan:\n1. 2dDetection block\n2. pick largest block\n3. fly away\n4. taskFinish", &skills())
                .unwrap();
        let listed: Vec<(&str, &str)> = plan.subgoals.iter().map(|s| (s.skill.as_str(), s.phrase.as_str())).collect();
        assert_eq!(listed, [("2dDetection", "block"), ("pick", "largest block"), ("taskFinish", "")]);
        assert_eq!(Plan::parse("no plan here", &skills()), None);
        assert_eq!(plan.text(), "Plan:\n1. 2dDetection block\n2. pick largest block\n3. taskFinish");
    }

    #[test]
    fn a_subgoal_is_ticked_by_a_successful_call_of_its_skill_on_an_object_its_phrase_names() {
        let mut plan =
            Plan::parse("1. 2dDetection block\n2. pick largest block\n3. put it in the bowl\n4. taskFinish", &skills())
                .unwrap();
        // A failed pick, or a pick of something the phrase does not name, ticks nothing.
        assert_eq!(plan.tick(&ran("pick", json!({"object": "yellow block"}), false)), None);
        assert_eq!(plan.tick(&ran("pick", json!({"object": "bowl"}), true)), None);
        assert_eq!(plan.tick(&ran("2dDetection", json!({"object": "blocks"}), true)), Some(0));
        assert_eq!(plan.tick(&ran("pick", json!({"object": "yellow block"}), true)), Some(1));
        assert_eq!(plan.tick(&ran("put", json!({"object1": "yellow block", "object2": "bowl"}), true)), Some(2));
        assert!(!plan.complete());
        let shown = plan.render();
        assert!(
            shown.contains("2. [x] pick largest block\n") && shown.contains("4. [ ] taskFinish  <- next"),
            "{shown}"
        );
        assert_eq!(plan.tick(&ran("taskFinish", json!({}), true)), Some(3));
        assert!(plan.complete());
    }

    #[test]
    fn a_colour_in_the_phrase_must_be_in_the_label() {
        let mut plan = Plan::parse("1. pick red block\n2. taskFinish", &skills()).unwrap();
        assert_eq!(plan.tick(&ran("pick", json!({"object": "blue block"}), true)), None);
        assert_eq!(plan.tick(&ran("pick", json!({"object": "red block"}), true)), Some(0));
    }

    #[test]
    fn the_feedback_line_asks_for_a_new_plan() {
        assert!(asks_to_replan("Feedback: replan, the drawer is closed.\nGoal: x"));
        assert!(!asks_to_replan("Feedback: pick succeeded.\nGoal: replan"));
    }

    #[test]
    fn the_plan_grammar_names_only_the_skills_and_ends_with_the_finish() {
        let g = grammar(&skills(), "taskFinish");
        assert!(g.contains("skill: \"2dDetection\" | \"pick\" | \"put\"\n"), "{g}");
        assert!(g.contains("item{0,13} number \". \" \"taskFinish\""), "{g}");
    }
}
