//! How far a task has got, from what the host saw: an instruction of parts ("Press the
//! button, then put the smaller block on the larger block.") is done part by part, each when a
//! call of the skill its verb names succeeds after the parts before it were done. The goal line
//! names what is left, so a model that put the smallest block on the largest one is told to put
//! the leftmost block in the bowl next, not the whole instruction again: on the two-part medium
//! tasks the 1.5B did the first part over and over until the step limit (eval-results/745a0c0).

use crate::memory::StepRecord;

/// The skill that completes a part of an instruction beginning with `verb`; `None` for a verb
/// the tabletop skills do not name.
pub fn completing_skill(verb: &str) -> Option<&'static str> {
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

/// Whether `word` (lower case) asks only to look ("find", "locate"): no skill completes it
/// and no object is named so. A part it begins is no part of [`parts`] (the looks it asks for
/// are needed by the parts after it anyway), and no detection query holds it: the 1.5B asked
/// for "find" seven times in one episode (`hidden-to-bowl-then-release` of
/// lightplan-sim-unseen, eval-results/1099b42/q15-unseen-bound).
pub fn is_look_verb(word: &str) -> bool {
    ["find", "locate", "look", "detect", "see", "search", "spot"].contains(&word)
}

/// Whether `word` (lower case) is a verb a part of an instruction may begin with: a skill's,
/// no object's name.
pub fn is_skill_verb(word: &str) -> bool {
    completing_skill(word).is_some()
}

/// One part of an instruction: its words (without the final stop) and the skill whose success
/// completes it, with the words that stand for its "it" when it had one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Part {
    /// The words, as the instruction has them ("put the leftmost block in the bowl").
    pub text: String,
    /// The skill that completes it ("put").
    pub skill: &'static str,
    /// The words of the part before that `text` holds in place of its "it" ("the block that
    /// sits on another block" of "put the leftmost block on it"), which [`resolved`] turns into
    /// the label of what that part moved once it is done.
    pub referred: Option<String>,
}

/// The parts of `instruction`, split at its commas ("then" after one is dropped) and at an
/// "and" before a new clause ([`clauses`]); a part
/// without a verb of its own takes the verb of the part before ("Put the black block on the pink
/// block, the white block on the orange block, then the purple block on the plate"). A part that
/// only asks to look ("Find the bowl and the plate first", [`is_look_verb`]) is left out, with
/// the parts that take its verb. `None` when the instruction does not read as a list of single
/// calls: a part that names no skill ("Wave at the bowl"), or one that needs the others to be
/// read ("put the blocks in it", "it" with no object before).
pub fn parts(instruction: &str) -> Option<Vec<Part>> {
    let text = instruction.trim().trim_end_matches('.');
    let mut out: Vec<Part> = Vec::new();
    // Whether the clause before only asked to look: "the plate first" of "Find the bowl and
    // the plate first" takes its verb.
    let mut looking = false;
    for piece in clauses(text) {
        let piece = ["and then ", "then ", "and "].iter().find_map(|p| piece.strip_prefix(p)).unwrap_or(piece);
        let first = piece.split_whitespace().next().unwrap_or_default().to_ascii_lowercase();
        if is_look_verb(&first) || (looking && ["the", "a", "an"].contains(&first.as_str())) {
            looking = true;
            continue;
        }
        looking = false;
        let (piece, referred) = match out.last() {
            Some(before) => referred(piece, before)?,
            None => (piece.to_string(), None),
        };
        let words: Vec<String> = piece.split_whitespace().map(|w| w.to_ascii_lowercase()).collect();
        if words.iter().any(|w| ["it", "them", "and"].contains(&w.as_str())) {
            return None;
        }
        let first = words.first()?;
        match (completing_skill(first), out.last()) {
            (Some(skill), _) => out.push(Part { text: piece.clone(), skill, referred }),
            (None, Some(before)) if ["the", "a", "an"].contains(&first.as_str()) => {
                let verb = before.text.split_whitespace().next().unwrap_or_default().to_ascii_lowercase();
                out.push(Part { text: format!("{verb} {piece}"), skill: before.skill, referred });
            }
            _ => return None,
        }
    }
    (!out.is_empty()).then_some(out)
}

/// The clauses of an instruction: its pieces between commas, each split again at an " and "
/// that a verb or an article follows ("Put the largest block in the bowl and the smallest
/// block on the plate": the 1.5B put the largest block on the plate, one goal line for both
/// having named the plate). An " and " inside a name ("the red and blue blocks") stays.
fn clauses(text: &str) -> Vec<&str> {
    let mut out = Vec::new();
    for piece in text.split(", ").map(str::trim) {
        let mut start = 0;
        for (at, _) in piece.match_indices(" and ") {
            let next = piece[at + 5..].split_whitespace().next().unwrap_or_default().to_ascii_lowercase();
            if next != "then" && (is_skill_verb(&next) || ["the", "a", "an"].contains(&next.as_str())) {
                out.push(piece[start..at].trim());
                start = at + 5;
            }
        }
        out.push(piece[start..].trim());
    }
    out
}

/// `piece` with an "it" that ends it or comes before a preposition read as the object of the
/// part `before` ("put the green block in it" after "Open the drawer": "put the green block in
/// the drawer"), so the goal line of what is left still says where, and the words put in its
/// place; `piece` unchanged without one, `None` when `before` names no object.
fn referred(piece: &str, before: &Part) -> Option<(String, Option<String>)> {
    let words: Vec<&str> = piece.split_whitespace().collect();
    if !words.iter().any(|w| w.eq_ignore_ascii_case("it")) {
        return Some((piece.to_string(), None));
    }
    // The object of `before`: its words after the verb (and "up"), up to a preposition, but
    // the one of a clause that says which ("the block that sits on another block onto the
    // plate": "goal line: put the leftmost block on the block that sits" told the 1.5B
    // nothing, `unstack-restack-hold-pink`, eval-results/e183977/q15-unseen-bound).
    const PREPOSITIONS: &[&str] = &["in", "into", "on", "onto", "off", "from", "to", "with", "near"];
    let mut object: Vec<&str> = Vec::new();
    let mut clause = false;
    for word in before.text.split_whitespace().skip(1).skip_while(|w| w.eq_ignore_ascii_case("up")) {
        let lower = word.to_ascii_lowercase();
        if ["that", "which"].contains(&lower.as_str()) {
            clause = true;
        } else if PREPOSITIONS.contains(&lower.as_str()) && !std::mem::take(&mut clause) {
            break;
        }
        object.push(word);
    }
    if object.first().is_none_or(|w| !["the", "a", "an"].contains(&w.to_ascii_lowercase().as_str())) {
        return None;
    }
    let object = format!("the {}", object[1..].join(" "));
    let text = words
        .iter()
        .map(|w| if w.eq_ignore_ascii_case("it") { object.as_str() } else { w })
        .collect::<Vec<_>>()
        .join(" ");
    Some((text, Some(object)))
}

/// Words that end the phrase naming a place: "in the drawer into the bowl".
pub const STOPS: &[&str] =
    &["then", "and", "so", "on", "in", "into", "onto", "of", "to", "from", "with", "that", "near", "nearest", "next"];

/// The kinds of place a task's words put something on or in: the last word of the phrase
/// after "on the", "in the", "into the", "onto the", "of the" ("top of the plate").
pub fn places(task: &str) -> Vec<String> {
    let words: Vec<String> = task.split_whitespace().map(str::to_ascii_lowercase).collect();
    let mut places = Vec::new();
    for (i, word) in words.iter().enumerate() {
        if !["on", "in", "into", "onto", "of"].contains(&word.as_str())
            || words.get(i + 1).map(String::as_str) != Some("the")
        {
            continue;
        }
        // The phrase after "the", up to a punctuation mark or a word that starts a new clause.
        let mut kind = None;
        for next in words.iter().skip(i + 2).take(3) {
            let bare = next.trim_end_matches(|c: char| !c.is_alphanumeric());
            if STOPS.contains(&bare) {
                break;
            }
            kind = Some(bare.to_string());
            if bare.len() != next.len() {
                break;
            }
        }
        if let Some(kind) = kind.filter(|k| !k.is_empty() && !places.contains(k)) {
            places.push(kind);
        }
    }
    places
}

/// The kinds of place the next part puts on or in (`done` of `parts` being done), when it puts
/// and names one: a put elsewhere does not do that part. Moving the top block onto the plate,
/// then told to "put the leftmost block on the largest block", the 1.5B put it on the plate
/// (`unstack-then-two-stacks`, eval-results/f7df28e+put-places/q15-long-bound).
pub fn next_places(parts: &[Part], done: usize) -> Vec<String> {
    parts.get(done).filter(|p| p.skill == "put").map(|p| places(&p.text)).unwrap_or_default()
}

/// How many of `parts` the calls in `history` have done, in order.
pub fn done(parts: &[Part], history: &[StepRecord]) -> usize {
    completions(parts, history).len()
}

/// The call that did each part done so far, in order.
fn completions<'h>(parts: &[Part], history: &'h [StepRecord]) -> Vec<&'h StepRecord> {
    let mut out = Vec::new();
    for record in history.iter().filter(|r| r.executed && r.outcome.is_success()) {
        if parts.get(out.len()).is_some_and(|p| record.skill() == Some(p.skill)) {
            out.push(record);
        }
    }
    out
}

/// `parts` with the words a part holds for its "it" ([`Part::referred`]) replaced by the name
/// of what the part before it moved, once that part is done: the object a put put down, or
/// the one another call named ("put the leftmost block on the white block" once "Move the
/// block that sits on another block onto the plate" moved the white block, which no longer
/// sits on another block).
pub fn resolved(parts: Vec<Part>, history: &[StepRecord]) -> Vec<Part> {
    let names: Vec<Option<String>> = completions(&parts, history)
        .iter()
        .map(|record| {
            record
                .held_name()
                .or_else(|| crate::schema::first_object_name(record.arguments()))
                .map(crate::memory::label_key)
        })
        .collect();
    parts
        .into_iter()
        .enumerate()
        .map(|(at, mut part)| {
            let name = at.checked_sub(1).and_then(|before| names.get(before)).cloned().flatten();
            if let Some(name) = name
                && part.referred.as_deref().is_some_and(|words| same_kind(&name, words))
                && let Some(words) = part.referred.take()
            {
                part.text = part.text.replacen(&words, &format!("the {name}"), 1);
            }
            part
        })
        .collect()
}

/// Whether the name a call gave names a thing of the kind `words` refer to: both end in the
/// same word ("white block" for "the block that sits on another block"). An open named "drawer
/// handle" did not make "put the green block in it" a put in the drawer handle: with the
/// handle as the place, no put was offered, the call fell back to the skills' own schemas and
/// three puts on a block's box were refused in a row (`green-into-drawer-and-close`,
/// `--ablate examples`, tenth sitting of docs/results.md).
fn same_kind(name: &str, words: &str) -> bool {
    let last = |text: &str| text.split_whitespace().last().map(str::to_ascii_lowercase);
    last(name).is_some_and(|kind| last(words) == Some(kind))
}

/// The skills that may not run now, `done` of `parts` being done: those that complete a later
/// part and not the next one, those of the parts done that no part left needs, and a pick while
/// the next part neither puts nor picks. Told "Press the button, then put the smaller block on
/// the larger block", the 1.5B picked the block first and never pressed (eval-results/996a95e);
/// with the green block in the drawer and "then close the drawer" left, it took the block out
/// and put it back until the step limit (eval-results/f7df28e+put-places/q15-long-bound). Any
/// other skill (a detection, an open the next part needs) stays the model's choice.
pub fn out_of_turn(parts: &[Part], done: usize) -> Vec<&'static str> {
    let Some(next) = parts.get(done) else { return Vec::new() };
    let mut out: Vec<&'static str> = Vec::new();
    // A put's own pick is never a later part's ("Put the green block in the box and the yellow
    // block on the plate, then pick up the blue block" offered no pick at all,
    // `box-plate-then-hold-blue` of lightplan-sim-unseen).
    let needed = |skill: &str| skill == next.skill || (next.skill == "put" && skill == "pick");
    for later in &parts[done + 1..] {
        if !needed(later.skill) && !out.contains(&later.skill) {
            out.push(later.skill);
        }
    }
    // Nor one whose parts are all done: with the stain wiped and "press the red button, then
    // put ..." left, the 1.5B wiped it again (`wipe-press-green-on-blue`,
    // eval-results/f7df28e+put-places/q15-long-bound).
    for before in &parts[..done] {
        if parts[done..].iter().all(|p| p.skill != before.skill) && !out.contains(&before.skill) {
            out.push(before.skill);
        }
    }
    if !["put", "pick"].contains(&next.skill) {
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
    let parts = resolved(parts, history);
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
    fn an_it_names_what_the_part_before_moved_once_it_is_done() {
        let task = "Move the block that sits on another block onto the plate, put the leftmost block on it, then pick up the pink block.";
        let all = parts(task).unwrap();
        assert_eq!(all[1].text, "put the leftmost block on the block that sits on another block");
        assert_eq!(all[1].referred.as_deref(), Some("the block that sits on another block"));
        assert_eq!(resolved(all.clone(), &[]), all, "nothing done: the words stay");
        let arguments = serde_json::json!({"object1": "White block", "object2": "plate"});
        let put = StepRecord::call(2, "put", arguments, ran(2, "put", true).outcome);
        let history = [ran(1, "pick", true), put];
        assert_eq!(resolved(all, &history)[1].text, "put the leftmost block on the white block");
        assert_eq!(remaining(task, &history), "Put the leftmost block on the white block, then pick up the pink block");
    }

    #[test]
    fn a_part_that_only_asks_to_look_is_no_part() {
        let skills = |text: &str| parts(text).map(|p| p.iter().map(|p| p.text.clone()).collect::<Vec<_>>());
        assert_eq!(
            skills(
                "Open the drawer, find the block in it and the bowl, put the block in the bowl, then release the button."
            ),
            Some(vec!["Open the drawer".into(), "put the block in the bowl".into(), "release the button".into()])
        );
        assert_eq!(
            skills(
                "Find the bowl and the plate first, then put the smallest block in the bowl, the rightmost block on the plate, and pick up the leftmost block."
            ),
            Some(vec![
                "put the smallest block in the bowl".into(),
                "put the rightmost block on the plate".into(),
                "pick up the leftmost block".into()
            ])
        );
        assert_eq!(parts("Find the red block."), None, "nothing to do but look");
        let looked = [ran(1, "2dDetection", true), ran(2, "open", true)];
        assert_eq!(
            remaining("Open the drawer, find the block in it, then press the button.", &looked),
            "Press the button"
        );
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
        // "it" is the object of the part before.
        let drawer = "Open the drawer, put the green block in it, then close the drawer.";
        assert_eq!(parts(drawer).unwrap()[1].text, "put the green block in the drawer");
        assert_eq!(
            remaining(drawer, &[ran(1, "open", true)]),
            "Put the green block in the drawer, then close the drawer"
        );
        // An open that named the drawer's handle opened the drawer: "it" stays the drawer.
        let handle = serde_json::json!({"object": "drawer handle", "box": [405, 238, 552, 288]});
        let opened = StepRecord::call(2, "open", handle, ran(2, "open", true).outcome);
        assert_eq!(
            remaining(drawer, &[ran(1, "2dDetection", true), opened]),
            "Put the green block in the drawer, then close the drawer"
        );
        let named = serde_json::json!({"object": "Drawer", "box": [405, 238, 552, 288]});
        let opened = StepRecord::call(2, "open", named, ran(2, "open", true).outcome);
        assert_eq!(remaining(drawer, &[opened]), "Put the green block in the drawer, then close the drawer");
        let held = parts("Pick up the red block, then put it on the plate.").unwrap();
        assert_eq!(held[1].text, "put the red block on the plate");
        // Parts that lean on each other otherwise stay one goal.
        assert!(parts("Put the blocks in the bowl, then close it, and wave.").is_none());
        let two =
            parts("Put the green block in the box and the yellow block on the plate, then pick up the blue block.");
        let two: Vec<String> = two.unwrap().into_iter().map(|p| p.text).collect();
        assert_eq!(
            two,
            ["Put the green block in the box", "put the yellow block on the plate", "pick up the blue block"]
        );
        assert!(parts("Put the red and blue blocks in the bowl, then wave.").is_none(), "no clause after the and");
        assert_eq!(
            remaining(
                "Press the red button, then put the green block on the blue block.",
                &[ran(1, "pushButton", true)]
            ),
            "Put the green block on the blue block"
        );
        assert_eq!(
            remaining("Open the drawer and put the blue block in it.", &[ran(1, "open", true)]),
            "Put the blue block in the drawer"
        );
        // One part, or a part no skill names: the whole instruction, always.
        assert_eq!(
            remaining("Put the blue block in the bowl.", &[ran(1, "put", true)]),
            "Put the blue block in the bowl"
        );
        assert!(parts("Sort the blocks, then wave.").is_none());
    }

    #[test]
    fn a_later_parts_skill_waits_for_the_parts_before_it() {
        let press = parts("Press the button, then put the smaller block on the larger block.").unwrap();
        assert_eq!(out_of_turn(&press, 0), ["put", "pick"], "a pick before the press is out of turn");
        assert_eq!(out_of_turn(&press, 1), ["pushButton"], "pressed: the put and its pick are next, not a press");
        assert!(out_of_turn(&press, 2).is_empty(), "all done");
        let puts = parts("Put the red block in the bowl, then press the button.").unwrap();
        assert_eq!(out_of_turn(&puts, 0), ["pushButton"], "the put's own pick stays offered");
        assert_eq!(out_of_turn(&puts, 1), ["put", "pick"], "put: no put nor pick before the press");
        let wipe = parts("Wipe the coffee stain, press the red button, then put the green block on the blue block.");
        let wipe = wipe.unwrap();
        assert_eq!(out_of_turn(&wipe, 1), ["put", "wipe", "pick"], "wiped: not again");
        assert_eq!(out_of_turn(&wipe, 2), ["wipe", "pushButton"], "pressed: the put and its pick are next");
        let three =
            parts("Move the top block onto the plate, put the red block on the largest block, then wipe the stain.");
        let three = three.unwrap();
        assert_eq!(next_places(&three, 0), ["plate"]);
        assert_eq!(next_places(&three, 1), ["block"]);
        assert!(next_places(&three, 2).is_empty(), "a wipe puts nowhere");
        let two = parts("Put the red block in the bowl, then put the blue block on the plate.").unwrap();
        assert!(out_of_turn(&two, 0).is_empty(), "one skill for both parts");
        let hold = parts("Put the green block in the box, then pick up the blue block.").unwrap();
        assert!(out_of_turn(&hold, 0).is_empty(), "the put's own pick is offered though a later part picks");
    }
}
