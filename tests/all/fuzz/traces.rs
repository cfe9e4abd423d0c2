//! The trace reader and the journal reader on a real trace, edited: neither panics; an edited
//! line of a chained trace is caught (the chain breaks, or the line is refused as an event);
//! a journal opened to be continued is one whose whole lines hold.

use super::{apply, edits, fuzz};
use lightplanner::planner::resume::Journal;
use lightplanner::trace::{self, Seal, chain::Chain};
use proptest::prelude::*;

/// A scripted run's trace (its lines, chained without a key).
fn scripted_trace() -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.jsonl");
    let status = crate::support::bin()
        .args(["run", "--task", "stack-red-on-blue", "--model", "scripted", "--json", "--trace"])
        .arg(&path)
        .env_remove(trace::chain::KEY_VAR)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    std::fs::read_to_string(&path).unwrap()
}

#[test]
fn an_edited_trace_is_read_or_refused_and_an_edit_never_passes_as_intact() {
    let original = scripted_trace();
    let events: Vec<serde_json::Value> = match serde_json::to_value(
        trace::check_text("run.jsonl", &original, Chain::new(None)).unwrap().events,
    )
    .unwrap()
    {
        serde_json::Value::Array(events) => events,
        _ => unreachable!(),
    };
    fuzz("traces/reader", 5000, edits(), |e| {
        let text = apply(&original, &e);
        let read = trace::check_text("fuzz.jsonl", &text, Chain::new(None));
        Ok(match read {
            Ok(checked) if text == original => {
                prop_assert!(matches!(checked.seal, Seal::Intact));
                "unchanged"
            }
            // An edit must not pass: a new, edited or removed line breaks the chain; only a
            // cut at a line's end (or a blank line) leaves what it reads intact, and then what
            // it reads is the original's first events.
            Ok(checked) => {
                let intact = matches!(checked.seal, Seal::Intact);
                let read = serde_json::to_value(&checked.events).unwrap();
                let prefix = serde_json::Value::Array(events[..checked.events.len().min(events.len())].to_vec());
                prop_assert!(!intact || read == prefix, "an edit read as intact:\n{text}");
                if intact { "cut, intact" } else { "chain broken" }
            }
            Err(_) => "refused",
        })
    });
}

#[test]
fn an_edited_journal_is_taken_up_only_when_its_whole_lines_hold() {
    let original = scripted_trace();
    // The journal without its `end`: a run that can be continued.
    let open: String = original.lines().take(original.lines().count() - 1).map(|l| format!("{l}\n")).collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("journal.jsonl");
    fuzz("traces/journal", 2500, edits(), |e| {
        let text = apply(&open, &e);
        std::fs::write(&path, &text).unwrap();
        Ok(match Journal::open(&path) {
            Ok(journal) => {
                // What it kept is whole lines of the original, in order.
                let kept = std::fs::read_to_string(&path).unwrap();
                prop_assert!(open.starts_with(&kept), "a journal taken up with an edited line:\n{kept}");
                prop_assert!(journal.setup().is_ok() || journal.events.is_empty());
                "taken up"
            }
            Err(_) => "refused",
        })
    });
}
