//! How far a task has got, from what the host saw: an instruction of parts ("Press the
//! button, then put the smaller block on the larger block.") is done part by part, each when a
//! call of the skill its verb names succeeds after the parts before it were done. The goal line
//! names what is left, so a model that put the smallest block on the largest one is told to put
//! the leftmost block in the bowl next, not the whole instruction again: on the two-part medium
//! tasks the 1.5B did the first part over and over until the step limit (eval-results/745a0c0).

use crate::memory::StepRecord;

/// The skill that completes a part of an instruction beginning with `verb`; `None` for a verb
/// the tabletop skills do not name.
fn completing_skill(verb: &str) -> Option<&'static str> {
    match verb {
        "put" | "place" | "move" | "stack" | "set" | "drop" => Some("put"),
        "press" | "push" | "release" => Some("pushButton"),
        "wipe" | "clean" => Some("wipe"),
        "open" => Some("open"),
        "close" | "shut" => Some("close"),
        "pick" | "grab" | "lift" | "take" => Some("pick"),
        _ => None,
    }
}

/// Whether `word` (lower case) is a verb a part of an instruction may begin with: a skill's,
/// no object's name.
pub fn is_skill_verb(word: &str) -> bool {
    completing_skill(word).is_some()
}

/// One part of an instruction: its words (without the final stop) and the skill whose success
/// completes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Part {
    /// The words, as the instruction has them ("put the leftmost block in the bowl").
    pub text: String,
    /// The skill that completes it ("put").
    pub skill: &'static str,
}

/// The parts of `instruction`, split at its commas ("then" after one is dropped); a part
/// without a verb of its own takes the verb of the part before ("Put the black block on the pink
/// block, the white block on the orange block, then the purple block on the plate"). `None`
/// when the instruction does not read as a list of single calls: a part that names no skill
/// ("Find the bowl and the plate first"), or one that needs the others to be read ("put the
/// green block in it") or asks for two ("in the box and the yellow block on the plate").
pub fn parts(instruction: &str) -> Option<Vec<Part>> {
    let text = instruction.trim().trim_end_matches('.');
    let mut out: Vec<Part> = Vec::new();
    for piece in text.split(", ").map(str::trim) {
        let piece = ["and then ", "then "].iter().find_map(|p| piece.strip_prefix(p)).unwrap_or(piece);
        let words: Vec<String> = piece.split_whitespace().map(|w| w.to_ascii_lowercase()).collect();
        if words.iter().any(|w| ["it", "them", "and"].contains(&w.as_str())) {
            return None;
        }
        let first = words.first()?;
        match (completing_skill(first), out.last()) {
            (Some(skill), _) => out.push(Part { text: piece.to_string(), skill }),
            (None, Some(before)) if ["the", "a", "an"].contains(&first.as_str()) => {
                let verb = before.text.split_whitespace().next().unwrap_or_default().to_ascii_lowercase();
                out.push(Part { text: format!("{verb} {piece}"), skill: before.skill });
            }
            _ => return None,
        }
    }
    (!out.is_empty()).then_some(out)
}

/// How many of `parts` the calls in `history` have done, in order.
pub fn done(parts: &[Part], history: &[StepRecord]) -> usize {
    let mut done = 0;
    for record in history.iter().filter(|r| r.executed && r.outcome.is_success()) {
        if parts.get(done).is_some_and(|p| record.skill() == Some(p.skill)) {
            done += 1;
        }
    }
    done
}

/// The skills that may not run yet, `done` of `parts` being done: those that complete a later
/// part and not the next one, and a pick while a later part puts and the next one neither
/// puts nor picks. Told "Press the button, then put the smaller block on the larger block",
/// the 1.5B picked the block first and never pressed (eval-results/996a95e). Any other skill
/// (a detection, an open the next part needs) stays the model's choice.
pub fn out_of_turn(parts: &[Part], done: usize) -> Vec<&'static str> {
    let Some(next) = parts.get(done) else { return Vec::new() };
    let mut out: Vec<&'static str> = Vec::new();
    for later in &parts[done + 1..] {
        if later.skill != next.skill && !out.contains(&later.skill) {
            out.push(later.skill);
        }
    }
    if out.contains(&"put") && !["put", "pick"].contains(&next.skill) {
        out.push("pick");
    }
    out
}

/// What the goal line names as the task: the instruction from its first part not yet done (the
/// last part once all are), without the final stop and with a capital first letter; the whole
/// instruction when it is one part.
pub fn remaining(instruction: &str, history: &[StepRecord]) -> String {
    let whole = instruction.trim().trim_end_matches('.').to_string();
    let Some(parts) = parts(instruction).filter(|p| p.len() > 1) else { return whole };
    let from = done(&parts, history).min(parts.len() - 1);
    if from == 0 {
        return whole;
    }
    let rest: Vec<&str> = parts[from..].iter().map(|p| p.text.as_str()).collect();
    let rest = rest.join(", then ");
    let mut chars = rest.chars();
    chars.next().map(|c| c.to_uppercase().chain(chars).collect()).unwrap_or(rest)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::outcome::{Outcome, Status};

    fn ran(step: usize, skill: &str, ok: bool) -> StepRecord {
        let status = if ok { Status::Success } else { Status::Failed };
        let outcome =
            Outcome { skill: skill.into(), status, result: None, feedback: None, cause: None, violations: vec![] };
        StepRecord::call(step, skill, serde_json::json!({}), outcome)
    }

    #[test]
    fn the_goal_names_the_parts_left_once_earlier_ones_succeeded() {
        let task = "Put the smallest block on the largest block, then put the leftmost block in the bowl.";
        let mut history = vec![ran(1, "2dDetection", true), ran(2, "pick", true)];
        assert_eq!(remaining(task, &history), task.trim_end_matches('.'));
        history.push(ran(3, "put", false));
        assert_eq!(remaining(task, &history), task.trim_end_matches('.'), "a failed put does nothing");
        history.push(ran(4, "put", true));
        assert_eq!(remaining(task, &history), "Put the leftmost block in the bowl");
        history.push(ran(5, "put", true));
        assert_eq!(remaining(task, &history), "Put the leftmost block in the bowl", "all done: the last part");
    }

    #[test]
    fn parts_take_their_skill_from_their_verb_or_the_one_before() {
        let press = parts("Press the button, then put the smaller block on the larger block.").unwrap();
        assert_eq!(press.iter().map(|p| p.skill).collect::<Vec<_>>(), ["pushButton", "put"]);
        let moved = parts("Move the red block into the bowl, and then the blue block onto the plate.").unwrap();
        assert_eq!(moved[1].text, "move the blue block onto the plate");
        let three = "Put the black block on the pink block, the white block on the orange block, then the purple block on the plate.";
        let history = [ran(1, "put", true)];
        assert_eq!(
            remaining(three, &history),
            "Put the white block on the orange block, then put the purple block on the plate"
        );
        // Parts that lean on each other stay one goal.
        assert!(parts("Open the drawer, put the green block in it, then close the drawer.").is_none());
        assert!(
            parts("Put the green block in the box and the yellow block on the plate, then pick up the blue block.")
                .is_none()
        );
        assert_eq!(
            remaining(
                "Press the red button, then put the green block on the blue block.",
                &[ran(1, "pushButton", true)]
            ),
            "Put the green block on the blue block"
        );
        // One part, or a part no skill names: the whole instruction, always.
        assert_eq!(
            remaining("Open the drawer and put the blue block in it.", &[ran(1, "open", true)]),
            "Open the drawer and put the blue block in it"
        );
        assert!(parts("Sort the blocks, then wave.").is_none());
    }

    #[test]
    fn a_later_parts_skill_waits_for_the_parts_before_it() {
        let press = parts("Press the button, then put the smaller block on the larger block.").unwrap();
        assert_eq!(out_of_turn(&press, 0), ["put", "pick"], "a pick before the press is out of turn");
        assert!(out_of_turn(&press, 1).is_empty(), "pressed: the put and its pick are next");
        assert!(out_of_turn(&press, 2).is_empty(), "all done");
        let puts = parts("Put the red block in the bowl, then press the button.").unwrap();
        assert_eq!(out_of_turn(&puts, 0), ["pushButton"], "the put's own pick stays offered");
        let two = parts("Put the red block in the bowl, then put the blue block on the plate.").unwrap();
        assert!(out_of_turn(&two, 0).is_empty(), "one skill for both parts");
    }
}
