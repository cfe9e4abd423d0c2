//! Worked examples retrieved per task: a bank of compact transcripts of generated tasks solved
//! by the oracle (`lightplanner bank build`), each step in the exact reply format — the memory
//! as the planner renders it, the reasoning writer's three lines, the action. For a task, the
//! `k` transcripts most similar to its instruction (by its words: the property it picks by, its
//! verbs, its nouns; a small model copies the example closest to its task best) are put before
//! the first `Task goal:` of the user turn, so the system text
//! and tools stay a prefix every task shares, and a task's examples are a prefix all its steps
//! share (the KV cache keeps both). No network and no second model: word overlap decides.
//!
//! What GPT-4 got in the paper's GPT-4 + LightPlanner setting: one worked example per task
//! type.

use crate::catalog::{self, Location};
use crate::diagnostic::Diagnostic;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;

/// Where the default bank lives in the catalog (committed; a test proves it is what
/// `bank build` makes now).
pub const DEFAULT_BANK: &str = "tasks/bank/bank.json";

/// One step of a worked example: what the model was shown and what it replied.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ExampleStep {
    /// The `Memories:` text of that step.
    pub memory: String,
    /// The reply: three reasoning lines and the action.
    pub reply: String,
    /// Steps of the run were left out before this one (the example jumps to how it ends).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub skipped: bool,
}

/// One worked example: a generated task's instruction and the steps that show its reasoning.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Example {
    /// The generated task it came from.
    pub task: String,
    /// The template that made the task (the kind of task).
    pub template: String,
    /// Its instruction.
    pub instruction: String,
    /// Its steps: the first (what to look for first), the decisive one (where a box is chosen)
    /// and the one after, then the last two (the action that completes the task and the finish).
    pub steps: Vec<ExampleStep>,
}

/// A bank of worked examples.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Bank {
    /// How it was made (the command, for a rebuild).
    pub made_by: String,
    /// The examples.
    pub examples: Vec<Example>,
}

/// Words that carry no meaning for similarity.
const STOP: &[&str] = &[
    "the", "a", "an", "it", "then", "and", "of", "to", "there", "is", "that", "its", "up", "off", "in", "into", "on",
    "onto", "from",
];
/// Words naming how an object is chosen: they decide what reasoning a task needs.
const PROPERTY: &[&str] = &[
    "largest",
    "biggest",
    "larger",
    "smallest",
    "smaller",
    "leftmost",
    "rightmost",
    "left",
    "right",
    "second",
    "nearest",
    "closest",
    "top",
    "sits",
    "stack",
    "hidden",
    "if",
    "otherwise",
];
/// Verbs naming the skills a task needs.
const VERBS: &[&str] =
    &["pick", "grab", "lift", "put", "place", "move", "stack", "press", "release", "wipe", "clean", "open", "close"];
/// Colours: they name objects of one scene, not kinds of task.
const COLOURS: &[&str] = &[
    "red", "blue", "green", "yellow", "orange", "purple", "pink", "white", "black", "teal", "maroon", "olive", "navy",
    "gold", "silver", "lime", "violet", "coral", "beige",
];

/// The content words of an instruction, lower case, singular.
fn words(text: &str) -> BTreeSet<String> {
    lightplanner_sim::perception::query_words(text).into_iter().filter(|w| !STOP.contains(&w.as_str())).collect()
}

/// The words of a phrase that name an object: its content words less the property words (how
/// it is chosen), the verbs and the small words ("the largest block" gives "block"); what a plan's
/// subgoal phrase must share with a call's object labels.
pub(crate) fn content_words(phrase: &str) -> BTreeSet<String> {
    words(phrase)
        .into_iter()
        .filter(|w| !PROPERTY.contains(&w.as_str()) && !VERBS.contains(&w.as_str()) && !SMALL.contains(&w.as_str()))
        .collect()
}

/// Words a plan's phrase may hold besides object names ("put it next to the bowl").
const SMALL: &[&str] =
    &["next", "beside", "with", "at", "by", "over", "under", "inside", "block's", "one", "all", "both"];

/// Property words of one family: the same comparison (areas, centres), told apart by a word.
const FAMILIES: &[&[&str]] = &[
    &["largest", "biggest", "larger", "smallest", "smaller"],
    &["leftmost", "rightmost", "left", "right", "second"],
    &["nearest", "closest"],
    &["top", "sits", "stack"],
    &["if", "otherwise"],
];

/// How much two instructions ask for the same kind of task. A shared property word counts
/// most (the same comparison, the same answer's wording), a property of the same family half
/// (the same comparison), a property word without its like a penalty; shared verbs count next
/// and a verb only one of them has is a penalty (a "pick up" task finishes where a "put" task
/// goes on: the actions after the choice differ); other shared nouns count one, colours least.
fn similarity(a: &BTreeSet<String>, b: &BTreeSet<String>) -> f64 {
    let family = |w: &str| FAMILIES.iter().position(|f| f.contains(&w));
    let mut score = 0.0;
    for w in a.intersection(b) {
        score += if PROPERTY.contains(&w.as_str()) {
            4.0
        } else if VERBS.contains(&w.as_str()) {
            2.0
        } else if COLOURS.contains(&w.as_str()) {
            0.25
        } else {
            1.0
        };
    }
    // Property words only one side has: a family both sides have counts once, half a shared
    // word; a word of a family the other side lacks costs.
    let unmatched = |one: &BTreeSet<String>, other: &BTreeSet<String>| -> Vec<Option<usize>> {
        one.difference(other).filter(|w| PROPERTY.contains(&w.as_str())).map(|w| family(w)).collect()
    };
    let (left, right) = (unmatched(a, b), unmatched(b, a));
    let mut kin: Vec<usize> = left.iter().flatten().filter(|f| right.contains(&Some(**f))).copied().collect();
    kin.sort_unstable();
    kin.dedup();
    score += 2.0 * kin.len() as f64;
    for f in left.iter().chain(&right) {
        if !f.is_some_and(|f| kin.contains(&f)) {
            score -= 2.0;
        }
    }
    let verbs = a.symmetric_difference(b).filter(|w| VERBS.contains(&w.as_str())).count();
    score -= verbs as f64;
    score
}

impl Bank {
    /// A bank with no example (a planner given it falls back to the built-in one-shot).
    pub fn empty() -> Bank {
        Bank { made_by: "empty".into(), examples: Vec::new() }
    }

    /// The bank in `location` (a file written by `bank build`).
    pub fn load(location: &Location) -> Result<Bank, Diagnostic> {
        let text = location.read_text().map_err(|e| Diagnostic::file(location, format!("cannot read: {e}")))?;
        serde_json::from_str(&text)
            .map_err(|e| Diagnostic::file(location, format!("not a bank of worked examples: {e}")))
    }

    /// The bank built into the binary.
    pub fn builtin() -> Result<Bank, Diagnostic> {
        Self::load(&Location::Builtin(DEFAULT_BANK.into()))
    }

    /// The `k` examples most like `instruction`, best first (no two with the same
    /// instruction: a second scene of the same words teaches nothing new).
    pub fn nearest(&self, instruction: &str, k: usize) -> Vec<&Example> {
        let query = words(instruction);
        let mut scored: Vec<(f64, &Example)> =
            self.examples.iter().map(|e| (similarity(&query, &words(&e.instruction)), e)).collect();
        scored.sort_by(|a, b| b.0.total_cmp(&a.0).then_with(|| a.1.task.cmp(&b.1.task)));
        let mut out: Vec<&Example> = Vec::new();
        for (_, example) in scored {
            if out.len() == k {
                break;
            }
            if out.iter().all(|e| e.instruction != example.instruction) {
                out.push(example);
            }
        }
        out
    }
}

/// The examples as the user turn shows them, before the task's own `Task goal:`.
pub fn render(examples: &[&Example]) -> String {
    if examples.is_empty() {
        return String::new();
    }
    let mut out = String::from(
        "Worked examples of other tasks in other scenes (copy how they reason, never their objects or boxes):\n",
    );
    for (i, example) in examples.iter().enumerate() {
        out.push_str(&format!("Example {}. Task goal: {}\n", i + 1, example.instruction));
        for (j, step) in example.steps.iter().enumerate() {
            let lead = match (j, step.skipped) {
                (0, _) => "Memories: ",
                (_, true) => "Later step. Memories: ",
                _ => "Next step. Memories: ",
            };
            out.push_str(&format!("{lead}{}\nReply:\n{}\n", step.memory, step.reply));
        }
        out.push_str(EXAMPLE_END);
        out.push('\n');
    }
    out.push_str("Now your task.\n");
    out
}

/// How many worked examples a user turn shows: the counterpart of [`render`], so `finetune`
/// can tell from its data which prompt profile the model was trained on.
pub fn shown_in(user_turn: &str) -> usize {
    user_turn.lines().filter(|line| *line == EXAMPLE_END).count()
}

/// The line that closes each rendered example (a reply's own text never holds it alone on a
/// line).
const EXAMPLE_END: &str = "End of example.";

/// Whether the catalog holds the default bank (a build without `tasks/bank/` has none).
pub fn has_builtin() -> bool {
    catalog::builtin_file(DEFAULT_BANK).is_some()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shown_in_counts_the_examples_render_wrote() {
        let bank = Bank::builtin().expect("the embedded bank loads");
        for k in 0..=3 {
            let shown = bank.nearest("put the largest block into the basket", k);
            assert_eq!(shown.len(), k, "the embedded bank holds at least 3 distinct tasks");
            let turn = format!("{}Task goal: pick up the red block\nMemories: none", render(&shown));
            assert_eq!(shown_in(&turn), k);
        }
    }
}
