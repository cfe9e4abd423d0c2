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
/// block from the left", "the block nearest to the plate"): the word after a comparison word,
/// or before "nearest" and "closest".
pub fn compared_kinds(instruction: &str) -> Vec<String> {
    let words: Vec<String> = instruction
        .split_whitespace()
        .map(|w| w.trim_matches(|c: char| !c.is_alphanumeric()).to_ascii_lowercase())
        .collect();
    let mut kinds: Vec<String> = Vec::new();
    for (i, word) in words.iter().enumerate() {
        if !crate::reasoning::is_comparison(word) {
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
                && !crate::progress::is_skill_verb(word);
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
        let found = record.outcome.result.as_ref().and_then(serde_json::Value::as_array).into_iter().flatten();
        for label in found.filter_map(|d| d.get("label").and_then(serde_json::Value::as_str)) {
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
