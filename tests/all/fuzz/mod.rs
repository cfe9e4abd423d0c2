//! Fuzzing with proptest, bounded for CI (about a minute in all): the action parser in every
//! dialect, the step grammar against the validator, the task, scene, profile, pack and schema
//! loaders, and the trace and journal readers. Inputs are the shipped files and real replies
//! and traces, edited at random (bytes, tokens of the format, whole JSON values), plus
//! arbitrary text. `LIGHTPLANNER_FUZZ_SCALE=N` runs N times as many cases (docs/reliability.md
//! gives the long runs' figures); each target prints its execution counts. A crash found is
//! kept as a named regression test beside its target.

mod grammar;
mod loaders;
mod parser;
mod traces;

use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use serde_json::Value;
use std::sync::Mutex;

/// Run `property` on `cases` inputs of `strategy` (times `LIGHTPLANNER_FUZZ_SCALE`); panics
/// with the shrunk failing input. Prints how many inputs ran and how they were classified.
pub fn fuzz<S: Strategy>(
    target: &str,
    cases: u32,
    strategy: S,
    property: impl Fn(S::Value) -> Result<&'static str, TestCaseError>,
) where
    S::Value: std::fmt::Debug,
{
    let scale: u32 = std::env::var("LIGHTPLANNER_FUZZ_SCALE").ok().and_then(|s| s.parse().ok()).unwrap_or(1);
    let config = Config { cases: cases * scale.max(1), failure_persistence: None, ..Config::default() };
    let mut runner = TestRunner::new_with_rng(
        config,
        proptest::test_runner::TestRng::deterministic_rng(proptest::test_runner::RngAlgorithm::ChaCha),
    );
    let classes: Mutex<std::collections::BTreeMap<&'static str, usize>> = Mutex::default();
    let started = std::time::Instant::now();
    let result = runner.run(&strategy, |input| {
        let class = property(input)?;
        *classes.lock().unwrap().entry(class).or_default() += 1;
        Ok(())
    });
    let classes = classes.into_inner().unwrap();
    let total: usize = classes.values().sum();
    eprintln!("fuzz {target}: {total} executions in {:.1} s: {classes:?}", started.elapsed().as_secs_f64());
    if let Err(e) = result {
        panic!("fuzz {target}: {e}");
    }
}

/// Pieces of the formats the inputs are written in, for insertion.
pub const TOKENS: &[&str] = &[
    "{",
    "}",
    "[",
    "]",
    "\"",
    "'",
    ",",
    ":",
    "=",
    "#",
    "\n",
    "[[",
    "]]",
    "null",
    "true",
    "false",
    "-1",
    "0",
    "-0",
    "1e308",
    "1e400",
    "-1e400",
    "NaN",
    "inf",
    "99999999999999999999",
    "0.5",
    "\"\"",
    "{}",
    "[]",
    "\\",
    "\\u0000",
    "\\ud800",
    "\u{0}",
    "\u{202e}",
    "é",
    "😀",
    "[action]",
    "[/action]",
    "<tool_call>",
    "</tool_call>",
    "<think>",
    "</think>",
    "\"name\"",
    "\"arguments\"",
    "\"box\"",
    "Feedback:",
    "Goal:",
    "Parameters:",
    "\"pick\"",
    "\"parameters\"",
    "```json",
    "```",
    "'name'",
    "None",
    "True",
    ": ",
    "\"[1, 2, 3, 4]\"",
];

/// One edit of a text.
#[derive(Debug, Clone)]
pub enum Edit {
    /// Remove `len` characters at the fraction `at` of the text.
    Delete(f64, usize),
    /// Insert a string.
    Insert(f64, String),
    /// Repeat `len` characters in place.
    Repeat(f64, usize),
    /// Cut the text there.
    Truncate(f64),
}

fn edit() -> impl Strategy<Value = Edit> {
    let at = 0.0..1.0f64;
    prop_oneof![
        (at.clone(), 1..40usize).prop_map(|(a, n)| Edit::Delete(a, n)),
        (at.clone(), proptest::sample::select(TOKENS)).prop_map(|(a, t)| Edit::Insert(a, t.to_string())),
        (at.clone(), any::<String>()).prop_map(|(a, t)| Edit::Insert(a, t)),
        (at.clone(), 1..200usize).prop_map(|(a, n)| Edit::Repeat(a, n)),
        at.prop_map(Edit::Truncate),
    ]
}

/// A few edits.
pub fn edits() -> impl Strategy<Value = Vec<Edit>> {
    proptest::collection::vec(edit(), 1..6)
}

/// `text` with `edits` applied, in order (positions on character boundaries).
pub fn apply(text: &str, edits: &[Edit]) -> String {
    let mut chars: Vec<char> = text.chars().collect();
    for edit in edits {
        let at = |f: f64| ((chars.len() as f64) * f) as usize;
        match edit {
            Edit::Delete(f, n) => {
                let start = at(*f);
                let end = (start + n).min(chars.len());
                chars.drain(start..end);
            }
            Edit::Insert(f, s) => {
                let start = at(*f);
                chars.splice(start..start, s.chars());
            }
            Edit::Repeat(f, n) => {
                let start = at(*f);
                let end = (start + n).min(chars.len());
                let piece: Vec<char> = chars[start..end].to_vec();
                chars.splice(end..end, piece);
            }
            Edit::Truncate(f) => chars.truncate(at(*f)),
        }
    }
    chars.into_iter().collect()
}

/// A JSON value that a well-formed file would not have in that place.
pub fn odd_value() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::from),
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        any::<f64>().prop_map(Value::from),
        ".{0,12}".prop_map(Value::from),
        "\\PC{300,2000}".prop_map(Value::from),
        Just(Value::Array(Vec::new())),
        Just(Value::Object(Default::default())),
        proptest::collection::vec(any::<f64>().prop_map(Value::from), 0..6).prop_map(Value::Array),
    ]
}

/// `value` with its `index`-th node (preorder, modulo the count) replaced by `by`, or (when
/// `drop`) removed from its object or array.
pub fn replace_node(value: &mut Value, index: usize, by: Value, drop: bool) {
    fn count(v: &Value) -> usize {
        1 + match v {
            Value::Array(a) => a.iter().map(count).sum(),
            Value::Object(o) => o.values().map(count).sum(),
            _ => 0,
        }
    }
    fn walk(v: &mut Value, target: &mut usize, by: &mut Option<Value>, drop: bool) -> bool {
        let children: Vec<String> = match v {
            Value::Array(a) => (0..a.len()).map(|i| i.to_string()).collect(),
            Value::Object(o) => o.keys().cloned().collect(),
            _ => Vec::new(),
        };
        for key in children {
            if *target == 0 {
                match v {
                    Value::Array(a) if drop => {
                        a.remove(key.parse().unwrap());
                    }
                    Value::Object(o) if drop => {
                        o.remove(&key);
                    }
                    Value::Array(a) => a[key.parse::<usize>().unwrap()] = by.take().unwrap(),
                    Value::Object(o) => o[&key] = by.take().unwrap(),
                    _ => unreachable!(),
                }
                return true;
            }
            *target -= 1;
            let child = match v {
                Value::Array(a) => &mut a[key.parse::<usize>().unwrap()],
                Value::Object(o) => o.get_mut(&key).unwrap(),
                _ => unreachable!(),
            };
            if walk(child, target, by, drop) {
                return true;
            }
        }
        false
    }
    let nodes = count(value);
    if nodes <= 1 {
        *value = by;
        return;
    }
    // Node 0 is the root: edit one of its descendants.
    let mut target = index % (nodes - 1);
    walk(value, &mut target, &mut Some(by), drop);
}

/// Every file with extension `ext` in the repository folder `dir` (not recursive), as text.
pub fn corpus(dir: &str, ext: &str) -> Vec<(String, String)> {
    let root = crate::support::repo_root().join(dir);
    let mut files: Vec<_> = std::fs::read_dir(&root)
        .unwrap_or_else(|e| panic!("{}: {e}", root.display()))
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == ext))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no .{ext} file in {dir}");
    files
        .into_iter()
        .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read_to_string(&p).unwrap()))
        .collect()
}
