//! Traces that cannot be edited unnoticed: five edits of a scripted run's trace (a box moved 3 px,
//! the model's text changed with the action left alone, an action and its outcome edited
//! together, a detection step inserted, an arm step inserted on a box no detection returned) all
//! fail `replay`, both as edited (the hash chain breaks) and re-chained by someone who knows the
//! format (the replay's own checks catch each). A trace cut before its `end` is incomplete, a
//! keyed trace re-chained without the key breaks, and a trace of the old format still replays
//! with a warning.

use super::{json_lines, run};
use crate::support::bin;
use lightplanner::trace::chain::{self, Chain};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// A scripted run of pick-largest-block (detect, pick the yellow block, finish), its trace lines
/// as JSON with the chain values taken off.
fn scripted_trace(dir: &Path, key: Option<&str>) -> (PathBuf, Vec<Value>) {
    let trace = dir.join("run.jsonl");
    let mut cmd = bin();
    cmd.args(["run", "--task", "pick-largest-block", "--model", "scripted", "--json", "--trace"]).arg(&trace);
    if let Some(key) = key {
        cmd.env(chain::KEY_VAR, key);
    }
    let (code, _, stderr) = run(&mut cmd);
    assert_eq!(code, 0, "{stderr}");
    let lines = std::fs::read_to_string(&trace).unwrap();
    let events = lines
        .lines()
        .map(|l| {
            let mut v: Value = serde_json::from_str(l).unwrap();
            assert!(v.as_object_mut().unwrap().remove("chain").is_some(), "every line is chained: {l}");
            v
        })
        .collect();
    (trace, events)
}

/// Write `events` to `path`, re-chained (as someone without the key would) or with the chain
/// values left as they were computed for the original (`stale`: the edit breaks it).
fn write(path: &Path, events: &[Value], stale: Option<&[String]>) {
    let mut chain = Chain::new(None);
    let mut out = String::new();
    for (i, event) in events.iter().enumerate() {
        let text = serde_json::to_string(event).unwrap();
        let value = match stale {
            Some(values) => values.get(i).cloned().unwrap_or_else(|| "0".repeat(64)),
            None => chain.value_for(&text),
        };
        chain.advance(value.clone());
        out.push_str(&chain::seal(&text, &value));
        out.push('\n');
    }
    std::fs::write(path, out).unwrap();
}

/// The chain values of the trace at `path`, line by line.
fn values(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines().map(|l| serde_json::from_str::<Value>(l).unwrap()["chain"].as_str().unwrap().to_string()).collect()
}

fn replay(path: &Path, key: Option<&str>) -> (i32, Value, String) {
    let mut cmd = bin();
    cmd.args(["replay", "--json"]).arg(path);
    match key {
        Some(key) => cmd.env(chain::KEY_VAR, key),
        None => cmd.env_remove(chain::KEY_VAR),
    };
    let (code, stdout, stderr) = run(&mut cmd);
    let report = json_lines(&stdout).pop().unwrap_or_else(|| panic!("no report: {stderr}"));
    (code, report, stderr)
}

fn event_at<'a>(events: &'a mut [Value], kind: &str, step: u64) -> &'a mut Value {
    events.iter_mut().find(|e| e["event"] == kind && e["step"] == step).unwrap_or_else(|| panic!("no {kind} at {step}"))
}

/// Insert a step before step `at` (later steps renumbered): its model output, action and outcome.
fn insert_step(events: &mut Vec<Value>, at: u64, reply: &str, action: Value, outcome: Value) {
    for e in events.iter_mut() {
        if let Some(step) = e["step"].as_u64().filter(|s| *s >= at) {
            e["step"] = json!(step + 1);
        }
    }
    let position = events.iter().position(|e| e["step"] == at + 1).unwrap();
    let new = [
        json!({"event": "model_output", "step": at, "text": reply, "prefill_ms": 0.0, "decode_ms": 0.0}),
        json!({"event": "action", "step": at, "action": action, "valid": true}),
        json!({"event": "outcome", "step": at, "outcome": outcome, "executed": true,
               "times": {"prefill_ms": 0.0, "decode_ms": 0.0, "parse_ms": 0.0, "validate_ms": 0.0, "skill_ms": 0.0}}),
    ];
    for (i, e) in new.into_iter().enumerate() {
        events.insert(position + i, e);
    }
}

/// An edit of a trace's events.
type Edit = Box<dyn Fn(&mut Vec<Value>)>;

/// The five edits, each a name and what it does to the events.
fn tampers() -> Vec<(&'static str, Edit)> {
    vec![
        (
            "a box moved 3 px",
            Box::new(|events: &mut Vec<Value>| {
                let action = event_at(events, "action", 2);
                let x0 = action["action"]["arguments"]["box"][0].as_f64().unwrap();
                action["action"]["arguments"]["box"][0] = json!(x0 + 3.0);
            }),
        ),
        (
            "the model's text changed, the action left alone",
            Box::new(|events: &mut Vec<Value>| {
                let reply = event_at(events, "model_output", 2);
                let text = reply["text"].as_str().unwrap().replace("yellow block", "red block");
                reply["text"] = json!(text);
            }),
        ),
        (
            "an action and its outcome edited together",
            Box::new(|events: &mut Vec<Value>| {
                event_at(events, "action", 2)["action"]["arguments"]["object"] = json!("red block");
                event_at(events, "outcome", 2)["outcome"]["feedback"] = json!("Picked up the red block.");
            }),
        ),
        (
            "a detection step inserted",
            Box::new(|events: &mut Vec<Value>| {
                let reply = "[action]{\"name\": \"2dDetection\", \"arguments\": {\"object\": \"block\"}}[/action]";
                let action = json!({"name": "2dDetection", "arguments": {"object": "block"}, "dialect": "native"});
                let outcome = json!({"skill": "2dDetection", "status": "success",
                                 "result": [{"label": "red block", "box": [300, 170, 440, 300], "score": 0.99}]});
                insert_step(events, 2, reply, action, outcome);
            }),
        ),
        (
            "an arm step on a box no detection returned",
            Box::new(|events: &mut Vec<Value>| {
                let args = json!({"object": "red button", "box": [10, 10, 50, 50]});
                let reply = format!("[action]{{\"name\": \"pushButton\", \"arguments\": {args}}}[/action]");
                let action = json!({"name": "pushButton", "arguments": args, "dialect": "native"});
                let outcome = json!({"skill": "pushButton", "status": "success", "feedback": "Pressed."});
                insert_step(events, 2, &reply, action, outcome);
            }),
        ),
    ]
}

#[test]
fn five_edits_of_a_trace_all_fail_replay_chained_or_not() {
    let dir = tempfile::tempdir().unwrap();
    let (trace, original) = scripted_trace(dir.path(), None);
    let (code, report, stderr) = replay(&trace, None);
    assert!(code == 0 && report["same"] == true && report["chain"] == "intact", "{report} {stderr}");
    let stale = values(&trace);
    for (name, edit) in tampers() {
        let mut events = original.clone();
        edit(&mut events);
        // As edited: the chain breaks at the first changed line.
        let edited = dir.path().join("edited.jsonl");
        write(&edited, &events, Some(&stale));
        let (code, report, stderr) = replay(&edited, None);
        assert!(code != 0 && report["chain"] == "broken", "{name}: {report}\n{stderr}");
        assert!(stderr.contains("the hash chain breaks"), "{name}: {stderr}");
        // Re-chained: the replay's own checks catch it.
        let rechained = dir.path().join("rechained.jsonl");
        write(&rechained, &events, None);
        let (code, report, stderr) = replay(&rechained, None);
        assert_eq!(report["chain"], "intact", "{name}: the re-chained trace verifies: {report}");
        let caught =
            !report["tampered"].as_array().unwrap().is_empty() || !report["mismatches"].as_array().unwrap().is_empty();
        assert!(code != 0 && report["same"] == false && caught, "{name}: replayed as same: {report}\n{stderr}");
    }
}

#[test]
fn a_cut_trace_is_incomplete_a_keyed_one_needs_its_key_and_an_old_one_replays_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let (trace, events) = scripted_trace(dir.path(), None);

    // Cut before its end.
    let text = std::fs::read_to_string(&trace).unwrap();
    let cut = dir.path().join("cut.jsonl");
    let lines: Vec<&str> = text.lines().collect();
    std::fs::write(&cut, lines[..lines.len() - 1].join("\n") + "\n").unwrap();
    let (code, report, stderr) = replay(&cut, None);
    assert!(code != 0 && report["complete"] == false && report["chain"] == "intact", "{report}");
    assert!(stderr.contains("incomplete"), "{stderr}");

    // Keyed: verifies with its key only; re-chained without it, it breaks.
    let keyed_dir = dir.path().join("keyed");
    std::fs::create_dir_all(&keyed_dir).unwrap();
    let (keyed, keyed_events) = scripted_trace(&keyed_dir, Some("a secret of this machine"));
    assert_eq!(replay(&keyed, Some("a secret of this machine")).1["chain"], "intact");
    assert_eq!(replay(&keyed, None).1["chain"], "broken", "a keyed chain is not plain SHA-256");
    let forged = keyed_dir.join("forged.jsonl");
    write(&forged, &keyed_events, None);
    let (code, report, _) = replay(&forged, Some("a secret of this machine"));
    assert!(code != 0 && report["chain"] == "broken", "{report}");

    // The old format (version 1, no chain): replays, with a warning that it is unchained.
    let old = dir.path().join("old.jsonl");
    let mut lines = String::new();
    for mut event in events {
        if event["event"] == "start" {
            event["version"] = json!(1);
        }
        lines.push_str(&serde_json::to_string(&event).unwrap());
        lines.push('\n');
    }
    std::fs::write(&old, lines).unwrap();
    let (code, report, stderr) = replay(&old, None);
    assert!(code == 0 && report["same"] == true && report["chain"] == "unchained", "{report}\n{stderr}");
    assert!(stderr.contains("unchained"), "{stderr}");
}
