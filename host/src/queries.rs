//! The names a detection may be asked: those the instruction's words and the detections so
//! far give, less those that would show again what memory already holds. The step grammar
//! offers only these under `bound`, and the oracle and the dataset writer keep to them, so no
//! worked example asks what a constrained model cannot.

use crate::memory::StepRecord;

/// Whether detection query `query` is or starts with one of `refused`, or is its first words
/// ("red" of "red button"), in any letter case: a query that starts with a refused one ("bowl
/// to get the boxes I need") looks for the same thing in more words, one of its first words
/// for less of it. What the step grammar's query pattern refuses, and what the oracle and the
/// dataset writer keep clear of, so the three agree.
pub fn is_refused(query: &str, refused: &[String]) -> bool {
    let query = query.to_ascii_lowercase();
    refused
        .iter()
        .map(|r| r.to_ascii_lowercase())
        .any(|r| query.starts_with(&r) || r.strip_prefix(query.as_str()).is_some_and(|after| after.starts_with(' ')))
}

/// The kinds of object the instruction compares ("block" of "the smaller block", "the second
/// block from the left", "the block nearest to the plate") or names two of ("the other block",
/// "another block"): the word after a comparison word or "other", or before "nearest" and
/// "closest". A look that missed the other block (`hidden-block-on-red-close-drawer` at seed
/// 3 found the yellow block alone) may then be asked again.
pub fn compared_kinds(instruction: &str) -> Vec<String> {
    let words: Vec<String> = instruction
        .split_whitespace()
        .map(|w| w.trim_matches(|c: char| !c.is_alphanumeric()).to_ascii_lowercase())
        .collect();
    let mut kinds: Vec<String> = Vec::new();
    for (i, word) in words.iter().enumerate() {
        if !crate::reasoning::is_comparison(word) && !["other", "another"].contains(&word.as_str()) {
            continue;
        }
        let before = ["nearest", "closest"].contains(&word.as_str()).then(|| i.checked_sub(1)).flatten();
        let kind = before.or(Some(i + 1)).and_then(|at| words.get(at));
        if let Some(kind) =
            kind.filter(|k| !k.is_empty() && !NOT_NAMES.contains(&k.as_str()) && !crate::reasoning::is_comparison(k))
            && !kinds.contains(kind)
        {
            kinds.push(kind.clone());
        }
    }
    kinds
}

/// Words that are no object's name: articles, places' prepositions, links between parts.
const NOT_NAMES: &[&str] = &[
    "the", "a", "an", "on", "in", "into", "onto", "of", "to", "from", "with", "then", "and", "or", "it", "its", "them",
    "that", "this", "is", "are", "up", "top", "by", "at", "for", "next", "near", "only", "if", "than", "there", "one",
    "all", "each", "every",
];

/// Words that say where or how an object lies, not what it is (with the comparisons of
/// `reasoning::is_comparison`): no detection label carries them,
/// so a query with them finds nothing. Asked "smallest block" and "largest block" twice each,
/// the 1.5B's detector returned nothing four times in one episode (eval-results/f7df28e,
/// `smallest-on-largest-leftmost-in-bowl`); the box that answers is found by the object's kind
/// ("block") and chosen by the comparison in the Parameters line.
const STATES: &[&str] = &[
    "left",
    "right",
    "first",
    "hidden",
    "other",
    "another",
    "otherwise",
    "where",
    "was",
    "sits",
    "goes",
    "go",
    "off",
    "down",
    "again",
    // "the pressed button" of "release the pressed button": the label says its colour, so the
    // 1.5B's "pressed button" came back empty 16 times in one episode
    // (`open-release-hidden-to-bowl`, eval-results/1099b42/q15-unseen-bound).
    "pressed",
];

/// The detection queries the step grammar offers under `bound`: the names the instruction's
/// words make (each run of its words between verbs, articles and prepositions, and every run
/// of one to three words within it: "red button", "coffee stain", "block", "drawer", never a
/// comparison such as "smallest"), every
/// label a detection has returned so far and its kind, and a found drawer's handle. The 1.5B asked for a "bottle" four
/// times on a task of blocks and a bowl, and for "object", "small" and "streak"
/// (eval-results/996a95e): no object of the task is called so. The shipped tasks' reference
/// plans and the bank's worked examples ask only such names.
pub fn query_words(instruction: &str, records: &[StepRecord], is_detection: &dyn Fn(&str) -> bool) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut add = |name: String| {
        if !name.is_empty() && !out.contains(&name) {
            out.push(name);
        }
    };
    let lower = instruction.to_ascii_lowercase();
    for clause in lower.split(|c: char| !(c.is_ascii_alphanumeric() || c == ' ' || c == '\'' || c == '-')) {
        let mut run: Vec<&str> = Vec::new();
        let words = clause.split_whitespace().chain(std::iter::once("."));
        for word in words {
            let named = word != "."
                && !NOT_NAMES.contains(&word)
                && !STATES.contains(&word)
                && !crate::reasoning::is_comparison(word)
                && !crate::progress::is_skill_verb(word)
                && !crate::progress::is_look_verb(word);
            if named {
                run.push(word);
                continue;
            }
            for start in 0..run.len() {
                for end in start + 1..=run.len().min(start + 3) {
                    add(run[start..end].join(" "));
                }
            }
            run.clear();
        }
    }
    for record in records.iter().filter(|r| r.executed && r.skill().is_some_and(is_detection)) {
        for label in labels_of(record) {
            let label = label.to_ascii_lowercase();
            let kind = crate::reasoning::class_of(&label).to_string();
            // A drawer is opened by its handle, labelled "<drawer> handle"
            // (`annotation::drawer_of`), which a query of the drawer's words does not return.
            if kind == "drawer" {
                add("handle".to_string());
                add(format!("{label} handle"));
            }
            add(kind);
            add(label);
        }
    }
    out
}

/// The successful detections whose every box still holds, newest first: those since the last
/// call that could have moved anything seen, but a look that found what a put since moved.
/// A pick that took what it picked moves only the object now held, whose box memory drops; a
/// press or a wipe moves nothing ([`crate::memory::Moved::still`]); a put moves the object it
/// put down and the block it put it on, nothing else. After a wipe the 1.5B looked again for
/// the button, the stain and the green block it had just found, seven looks before its press
/// (`wipe-press-green-on-blue`); after putting a block in the box it looked for the bowl, the
/// box and the plate again (`nearest-plate-in-box-largest-in-bowl`, eval-results/19f8608).
fn looks_since_move<'r>(records: &'r [StepRecord], is_detection: &dyn Fn(&str) -> bool) -> Vec<&'r StepRecord> {
    let mut fresh = Vec::new();
    // The names of what the puts after the look at hand moved.
    let mut moved: Vec<&str> = Vec::new();
    for record in records.iter().rev().filter(|r| r.executed) {
        let succeeded = record.outcome.is_success();
        if record.skill().is_some_and(is_detection) {
            if succeeded && !shows_any(record, &moved) {
                fresh.push(record);
            }
        } else if succeeded && (record.moved.took.is_some() || record.moved.still) {
            continue;
        } else if let Some(held) = record.held_name()
            && succeeded
            && record.moved.drawer.is_none()
        {
            moved.push(held);
            if record.moved.covered.is_some() {
                moved.extend(place_of(record));
            }
        } else {
            break;
        }
    }
    fresh
}

/// The name of the place a put named (its object argument other than the held one).
fn place_of(record: &StepRecord) -> Option<&str> {
    let arguments = record.arguments();
    crate::schema::OBJECT_ARGUMENTS
        .iter()
        .filter(|field| **field != crate::schema::HELD_ARGUMENT)
        .find_map(|field| arguments.get(*field))
        .and_then(serde_json::Value::as_str)
}

/// Whether a look asked for or found one of the `moved` objects: by its name, or by its kind
/// when a call named it by its kind alone ("block").
fn shows_any(look: &StepRecord, moved: &[&str]) -> bool {
    let names = |label: &str, name: &str| {
        label.eq_ignore_ascii_case(name) || crate::reasoning::class_of(label).eq_ignore_ascii_case(name)
    };
    query_of(look).into_iter().chain(labels_of(look)).any(|label| moved.iter().any(|name| names(label, name)))
}

/// The labels a detection's result lists, in its order.
fn labels_of(look: &StepRecord) -> impl Iterator<Item = &str> {
    let found = look.outcome.result.as_ref().and_then(serde_json::Value::as_array).into_iter().flatten();
    found.filter_map(|d| d.get("label").and_then(serde_json::Value::as_str))
}

/// The query a detection was asked.
fn query_of(record: &StepRecord) -> Option<&str> {
    crate::schema::first_object_name(record.arguments())
}

/// The detection skill and the queries the step grammar refuses now: the object the gripper
/// holds, and for each look whose boxes still hold ([`looks_since_move`]) its query, if it
/// found something, and every label found (asking for them again shows
/// the same), and in the grammar any query starting with one of them; any other stays
/// offered. On seven medium tasks the 1.5B asked 64 detections, 13 of them the one it had
/// just asked and 20 for what a look since the last move had found (eval-results/ab6a09d).
///
/// A kind the instruction compares (`compared`, [`crate::queries::compared_kinds`]) stays
/// offered as a query while those looks found fewer than two objects of it: a comparison needs
/// two. A noisy look found only the blue block of two, the press after it no longer made
/// "block" new, and the 1.5B took the blue block as "the smaller block"
/// (`press-then-smaller-on-larger`).
pub fn refused_queries(
    records: &[StepRecord],
    is_detection: &dyn Fn(&str) -> bool,
    compared: &[String],
) -> Option<(String, Vec<String>)> {
    let looks = looks_since_move(records, is_detection);
    let any_look = || records.iter().rev().filter(|r| r.executed).find(|r| r.skill().is_some_and(is_detection));
    let skill = looks.first().copied().or_else(any_look)?.skill()?.to_string();
    // The object in the gripper: no look shows it where it lies (holding the blue block, the
    // 1.5B asked for "blue block" twice and found nothing, `green-in-box-blue-in-bowl`,
    // eval-results/f7df28e+put-places/q15-long-bound).
    let mut refused: Vec<String> = held(records).map(str::to_string).into_iter().collect();
    let mut found_labels: Vec<&str> = Vec::new();
    for look in looks.iter().rev().filter(|l| l.skill() == Some(skill.as_str())) {
        let labels: Vec<&str> = labels_of(look).collect();
        for label in &labels {
            if !found_labels.contains(label) {
                found_labels.push(label);
            }
        }
        for text in query_of(look).into_iter().chain(labels) {
            if !refused.iter().any(|r| r.eq_ignore_ascii_case(text)) {
                refused.push(text.to_string());
            }
        }
    }
    for kind in compared {
        let of_kind = found_labels.iter().filter(|l| crate::reasoning::class_of(l).eq_ignore_ascii_case(kind)).count();
        if of_kind < 2 {
            refused.retain(|r| !r.eq_ignore_ascii_case(kind));
        }
    }
    for query in empty_again(records, is_detection, &skill) {
        if !refused.iter().any(|r| r.eq_ignore_ascii_case(&query)) {
            refused.push(query);
        }
    }
    Some((skill, refused))
}

/// How many times a query may come back empty, with nothing moved in between, before it is
/// refused: twice, so that one empty result a fault made ([`crate::capability::faults`]) is
/// asked again, and no more.
const EMPTY_TIMES: usize = 2;

/// The queries of detection `skill` that came back empty [`EMPTY_TIMES`] times since the last
/// call that succeeded at anything but a detection (a move may uncover what was hidden): asked
/// again, they find nothing again. The 1.5B asked "pressed button" 16 times in one episode,
/// each empty (`open-release-hidden-to-bowl`, eval-results/1099b42/q15-unseen-bound).
fn empty_again(records: &[StepRecord], is_detection: &dyn Fn(&str) -> bool, skill: &str) -> Vec<String> {
    let mut counts: Vec<(String, usize)> = Vec::new();
    for record in records.iter().rev().filter(|r| r.executed) {
        let detection = record.skill().is_some_and(is_detection);
        if !detection && record.outcome.is_success() {
            break;
        }
        let empty = record.skill() == Some(skill) && !record.outcome.is_success() && labels_of(record).next().is_none();
        if let Some(query) = query_of(record).filter(|_| empty).map(str::to_ascii_lowercase) {
            match counts.iter_mut().find(|(q, _)| *q == query) {
                Some((_, n)) => *n += 1,
                None => counts.push((query, 1)),
            }
        }
    }
    counts.into_iter().filter(|(_, n)| *n >= EMPTY_TIMES).map(|(q, _)| q).collect()
}

/// The name of the object the gripper holds, as the call that took it named it: the last call
/// that took something ([`crate::memory::Moved::took`]) with no call naming a held object
/// ([`crate::schema::HELD_ARGUMENT`], a put, even one that failed: it may have dropped it) after
/// it.
fn held(records: &[StepRecord]) -> Option<&str> {
    let mut held = None;
    for record in records.iter().filter(|r| r.executed) {
        if record.outcome.is_success() && record.moved.took.is_some() {
            held = crate::schema::first_object_name(record.arguments());
        } else if record.held_name().is_some() {
            held = None;
        }
    }
    held
}
