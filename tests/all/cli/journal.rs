//! Nothing lost, nothing repeated: a scripted run's journal cut after every line (and with a
//! torn last line) is taken up by `run --resume` to the goal; scripted runs killed with
//! SIGKILL at random moments (24 kills here, 300 in the ignored long variant) resume to the
//! goal with every intent resolved exactly once; a finished or edited journal is refused.

use super::{json_lines, run};
use crate::support::bin;
use lightplanner::trace::chain;
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};
use serde_json::Value;
use std::path::Path;
use std::time::Instant;

/// Four steps with two motions: detect, pick red, put it on blue, finish.
const TASK: &str = "stack-red-on-blue";

fn scripted_run(trace: &Path) -> std::process::Command {
    let mut cmd = bin();
    cmd.args(["run", "--task", TASK, "--model", "scripted", "--json", "--trace"]).arg(trace);
    cmd.env_remove(chain::KEY_VAR);
    cmd
}

fn resume_cmd(trace: &Path) -> std::process::Command {
    let mut cmd = bin();
    cmd.args(["run", "--json", "--resume"]).arg(trace);
    cmd.env_remove(chain::KEY_VAR);
    cmd
}

/// Resume `trace` to its end; its summary.
fn resume(trace: &Path) -> Value {
    let (code, stdout, stderr) = run(&mut resume_cmd(trace));
    assert_eq!(code, 0, "resume of {} failed:\n{stderr}", trace.display());
    json_lines(&stdout).pop().unwrap_or_else(|| panic!("no summary: {stderr}"))
}

fn events(text: &str) -> Vec<Value> {
    text.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}"))).collect()
}

/// What the journal must show after any number of kills and resumes, or why it does not.
fn journal_faults(events: &[Value]) -> Vec<String> {
    let mut faults = Vec::new();
    let at = |kind: &str, step: &Value| -> Vec<usize> {
        events.iter().enumerate().filter(|(_, e)| e["event"] == kind && &e["step"] == step).map(|(i, _)| i).collect()
    };
    if events.first().map(|e| &e["event"]) != Some(&Value::from("start")) {
        faults.push("it does not start with `start`".into());
    }
    if events.iter().filter(|e| e["event"] == "start").count() != 1 {
        faults.push("more than one `start`".into());
    }
    for (i, event) in events.iter().enumerate() {
        match event["event"].as_str() {
            Some("intent") => {
                // Every motion announced is resolved exactly once, after its announcement.
                let outcomes = at("outcome", &event["step"]);
                if outcomes.len() != 1 || outcomes[0] < i {
                    faults.push(format!("the intent of step {} has outcomes at {outcomes:?}", event["step"]));
                }
            }
            Some("outcome") if at("outcome", &event["step"]).len() != 1 => {
                faults.push(format!("step {} has more than one outcome", event["step"]));
            }
            Some("resume") if !event["pending"].is_null() => {
                let outcome = at("outcome", &event["pending"]).into_iter().find(|j| *j > i).map(|j| &events[j]);
                let interrupted =
                    outcome.is_some_and(|o| o["executed"] == false && o["outcome"]["cause"] == "interrupted");
                if !interrupted {
                    faults.push(format!("the pending step {} is not resolved as interrupted", event["pending"]));
                }
            }
            _ => {}
        }
    }
    match events.last() {
        Some(end) if end["event"] == "end" && end["summary"]["success"] == true => {}
        other => faults.push(format!("it does not end in success: {other:?}")),
    }
    for (i, event) in events.iter().enumerate() {
        for error in trace_schema().iter_errors(event) {
            faults.push(format!("line {}: {error}", i + 1));
        }
    }
    faults
}

/// schemas/trace.schema.json, compiled once.
fn trace_schema() -> &'static jsonschema::Validator {
    static SCHEMA: std::sync::OnceLock<jsonschema::Validator> = std::sync::OnceLock::new();
    SCHEMA.get_or_init(|| {
        let text = std::fs::read_to_string(crate::support::repo_root().join("schemas/trace.schema.json")).unwrap();
        jsonschema::draft202012::new(&serde_json::from_str(&text).unwrap()).unwrap()
    })
}

fn replay_exits_zero(trace: &Path) {
    let mut cmd = bin();
    cmd.args(["replay", "--json"]).arg(trace).env_remove(chain::KEY_VAR);
    let (code, stdout, stderr) = run(&mut cmd);
    assert_eq!(code, 0, "replay of the resumed journal {}:\n{stdout}\n{stderr}", trace.display());
}

#[test]
fn a_journal_cut_after_any_line_resumes_to_the_goal() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole.jsonl");
    let (code, _, stderr) = run(&mut scripted_run(&whole));
    assert_eq!(code, 0, "{stderr}");
    let text = std::fs::read_to_string(&whole).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let kinds: Vec<String> = events(&text).iter().map(|e| e["event"].as_str().unwrap().to_string()).collect();
    assert!(kinds.iter().filter(|k| *k == "intent").count() >= 2, "the run moves the arm twice: {kinds:?}");
    let mut pending_seen = 0;
    // Every cut before the `end`, with the next line torn in half or not.
    for cut in 1..lines.len() {
        for torn in [false, true] {
            let label = format!("cut after line {cut} ({}){}", kinds[cut - 1], if torn { ", torn" } else { "" });
            let trace = dir.path().join(format!("cut-{cut}-{torn}.jsonl"));
            let mut kept: String = lines[..cut].iter().map(|l| format!("{l}\n")).collect();
            let before = kept.clone();
            if torn {
                kept.push_str(&lines[cut][..lines[cut].len() / 2]);
            }
            std::fs::write(&trace, &kept).unwrap();
            let summary = resume(&trace);
            assert_eq!(summary["success"], true, "{label}: {summary}");
            let after = std::fs::read_to_string(&trace).unwrap();
            assert!(after.starts_with(&before), "{label}: the journal's whole lines were not kept as written");
            let after_events = events(&after);
            let faults = journal_faults(&after_events);
            assert!(faults.is_empty(), "{label}: {faults:?}\n{after}");
            pending_seen += usize::from(after_events.iter().any(|e| e["event"] == "resume" && !e["pending"].is_null()));
            replay_exits_zero(&trace);
        }
    }
    assert!(pending_seen >= 4, "cuts after each intent leave an action pending: {pending_seen}");
}

#[test]
fn a_finished_or_edited_journal_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let trace = dir.path().join("run.jsonl");
    assert_eq!(run(&mut scripted_run(&trace)).0, 0);
    let (code, _, stderr) = run(&mut resume_cmd(&trace));
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("the run already ended (finished)"), "{stderr}");
    // An edited line (the chain breaks) is refused, naming the line.
    let text = std::fs::read_to_string(&trace).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let cut: String = lines[..lines.len() - 1].iter().map(|l| format!("{l}\n")).collect();
    let edited = cut.replacen("\"seed\":0", "\"seed\":7", 1);
    assert_ne!(edited, cut);
    std::fs::write(&trace, edited).unwrap();
    let (code, _, stderr) = run(&mut resume_cmd(&trace));
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains(":1:") || stderr.contains("line 1"), "names the broken line: {stderr}");
    assert!(stderr.contains("hash chain"), "{stderr}");
}

/// Where the kills landed.
#[derive(Debug, Default)]
struct Kills {
    /// During a motion this process started (its intent on disk, no outcome).
    mid_motion: usize,
    /// Before the process wrote anything (starting, loading, rebuilding its world).
    starting: usize,
    /// Anywhere else (the model's turn, between motions).
    elsewhere: usize,
    /// Runs, each killed up to three times and resumed to its end.
    runs: usize,
}

/// Kill a scripted run (its motions taking real time) at random moments, resume after each
/// kill, `kills` kills in all.
fn kill_and_resume(kills: usize, seed: u64) -> Kills {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // How long an unkilled run takes: kills are spread over it.
    let reference = dir.path().join("reference.jsonl");
    let started = Instant::now();
    let (code, _, stderr) = run(scripted_run(&reference).env("LIGHTPLANNER_SIM_REALTIME", "0.5"));
    assert_eq!(code, 0, "{stderr}");
    let span = started.elapsed();
    let (mut done, mut landed) = (0, Kills::default());
    while done < kills {
        landed.runs += 1;
        let runs = landed.runs;
        let trace = dir.path().join(format!("run-{runs}.jsonl"));
        let mut first = true;
        let mut kills_this_run = 0;
        loop {
            let mut cmd = if first { scripted_run(&trace) } else { resume_cmd(&trace) };
            if first && trace.exists() {
                std::fs::remove_file(&trace).unwrap();
            }
            let lines_before = std::fs::read_to_string(&trace).map_or(0, |t| t.matches('\n').count());
            let log = dir.path().join("last.log");
            let mut child = cmd
                .env("LIGHTPLANNER_SIM_REALTIME", "0.5")
                .stdout(std::process::Stdio::null())
                .stderr(std::fs::File::create(&log).unwrap())
                .spawn()
                .unwrap();
            let wait = span.mul_f64(rng.random_range(0.05..1.0));
            std::thread::sleep(wait);
            let exited = child.try_wait().unwrap();
            // At most three kills a run: the kills spread over many runs' starts.
            if exited.is_some() || done >= kills || kills_this_run == 3 {
                let status = child.wait().unwrap();
                let log = std::fs::read_to_string(&log).unwrap_or_default();
                let text = std::fs::read_to_string(&trace).unwrap_or_default();
                assert!(status.success(), "run {runs} exited with {status}:\n{log}\n{text}");
                break;
            }
            child.kill().unwrap();
            child.wait().unwrap();
            done += 1;
            kills_this_run += 1;
            if !trace.exists() || !std::fs::read_to_string(&trace).unwrap().contains('\n') {
                // Killed before the journal's first line: the run starts again from nothing.
                landed.starting += 1;
                continue;
            }
            first = false;
            let text = std::fs::read_to_string(&trace).unwrap();
            let last = text.lines().filter_map(|l| serde_json::from_str::<Value>(l).ok()).next_back();
            if last.as_ref().is_some_and(|e| e["event"] == "end") {
                // The kill landed as the run was exiting, its journal already ended.
                break;
            }
            let lines = text.matches('\n').count();
            if lines == lines_before {
                landed.starting += 1;
            } else if last.is_some_and(|e| e["event"] == "intent") {
                landed.mid_motion += 1;
            } else {
                landed.elsewhere += 1;
            }
        }
        if trace.exists() {
            let text = std::fs::read_to_string(&trace).unwrap();
            let mut final_events = events(&text);
            if final_events.last().is_some_and(|e| e["event"] != "end") {
                resume(&trace);
                final_events = events(&std::fs::read_to_string(&trace).unwrap());
            }
            let faults = journal_faults(&final_events);
            assert!(faults.is_empty(), "run {runs}: {faults:?}\n{text}");
            replay_exits_zero(&trace);
        }
    }
    landed
}

#[test]
fn scripted_runs_killed_at_random_moments_resume_to_the_goal() {
    let landed = kill_and_resume(24, 27);
    eprintln!("24 kills: {landed:?}");
}

/// The long variant: `cargo test --test all -- --ignored killed_300_times`.
#[test]
#[ignore = "long (about 15 minutes): the 300-kill run docs/reliability.md reports"]
fn scripted_runs_killed_300_times_resume_to_the_goal() {
    let started = Instant::now();
    let landed = kill_and_resume(300, 2027);
    println!("300 kills, every run resumed to the goal: {landed:?}; {:.0} s", started.elapsed().as_secs_f64());
}

/// The trace of the only task a server wrote into `dir`, once its last line is a motion's
/// intent (the arm moving now).
fn wait_for_motion(dir: &Path) -> std::path::PathBuf {
    let started = Instant::now();
    loop {
        assert!(started.elapsed().as_secs() < 60, "no motion began in {}", dir.display());
        let file = std::fs::read_dir(dir).unwrap().flatten().map(|e| e.path()).next();
        if let Some(file) = file {
            let text = std::fs::read_to_string(&file).unwrap_or_default();
            let last = text.lines().next_back().and_then(|l| serde_json::from_str::<Value>(l).ok());
            if last.is_some_and(|e| e["event"] == "intent" && e["skill"] == "pick") {
                return file;
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

fn submit(server: &super::Server) -> u64 {
    let body = serde_json::json!({"task": TASK}).to_string();
    let (status, reply) = server.request("POST", "/tasks", Some(&body), &[]);
    assert_eq!(status, 202, "{reply}");
    serde_json::from_str::<Value>(&reply).unwrap()["id"].as_u64().unwrap()
}

/// Every item of task `id`'s event stream, read to its end.
fn stream_of(server: &super::Server, id: u64) -> Vec<Value> {
    let (_, stream) = server.request("GET", &format!("/tasks/{id}/events"), None, &[]);
    stream.lines().filter_map(|l| l.strip_prefix("data: ")).map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[test]
fn serve_estop_cuts_off_a_motion_the_arm_holds_and_the_journal_resumes() {
    cut_off_over_serve("/estop", r#"{"estopped":1}"#);
}

/// `POST /stop` while a motion runs acts as the e-stop does (after its step it would home).
#[test]
fn serve_stop_during_a_motion_cuts_it_off_too() {
    cut_off_over_serve("/stop", r#"{"stopped":1}"#);
}

/// Post `path` well into a pick of a served task: the pick is cut off, the arm holds, the
/// journal records it and `run --resume` takes the task to its goal.
fn cut_off_over_serve(path: &str, reply_expected: &str) {
    let traces = tempfile::tempdir().unwrap();
    let dir = traces.path().to_str().unwrap();
    let server =
        super::Server::start_with_env("scripted", &["--trace-dir", dir], &[("LIGHTPLANNER_SIM_REALTIME", "1")]);
    let id = submit(&server);
    let trace = wait_for_motion(traces.path());
    // Well into the pick (about 5 s of motion here), the arm away from home.
    std::thread::sleep(std::time::Duration::from_millis(700));
    let (status, reply) = server.request("POST", path, Some("{}"), &[]);
    assert_eq!((status, reply.as_str()), (200, reply_expected));
    let items = stream_of(&server, id);
    let end = items.last().unwrap();
    assert_eq!(end["summary"]["end"], "e-stopped", "{end}");
    let arm = items.iter().find(|i| i["type"] == "arm").unwrap_or_else(|| panic!("{items:?}"));
    assert_eq!(arm["home"], false, "an e-stop sends no homing motion: {arm}");
    drop(server);
    let journal = events(&std::fs::read_to_string(&trace).unwrap());
    let interrupted = journal.iter().find(|e| e["event"] == "interrupted").expect("the journal records the cut");
    assert_eq!(interrupted["skill"], "pick");
    assert!(!journal.iter().any(|e| e["event"] == "outcome" && e["step"] == interrupted["step"]));
    let summary = resume(&trace);
    assert_eq!(summary["success"], true, "{summary}");
    let faults = journal_faults(&events(&std::fs::read_to_string(&trace).unwrap()));
    assert!(faults.is_empty(), "{faults:?}");
    replay_exits_zero(&trace);
}

#[test]
fn serve_killed_mid_motion_takes_the_task_up_when_started_again() {
    let traces = tempfile::tempdir().unwrap();
    let dir = traces.path().to_str().unwrap();
    let realtime = [("LIGHTPLANNER_SIM_REALTIME", "1")];
    let mut server = super::Server::start_with_env("scripted", &["--trace-dir", dir], &realtime);
    submit(&server);
    let trace = wait_for_motion(traces.path());
    server.child.kill().unwrap();
    server.child.wait().unwrap();
    let server = super::Server::start_with_env("scripted", &["--trace-dir", dir], &[]);
    let (_, list) = server.request("GET", "/tasks", None, &[]);
    let tasks: Vec<Value> = serde_json::from_str(&list).unwrap();
    let resumed = tasks.iter().find(|t| t["resumed"] == true).unwrap_or_else(|| panic!("nothing resumed: {list}"));
    assert_eq!(resumed["trace_file"], trace.display().to_string(), "{resumed}");
    let items = stream_of(&server, resumed["id"].as_u64().unwrap());
    assert_eq!(items.last().unwrap()["summary"]["success"], true, "{items:?}");
    let journal = events(&std::fs::read_to_string(&trace).unwrap());
    let faults = journal_faults(&journal);
    assert!(faults.is_empty(), "{faults:?}");
    assert!(journal.iter().any(|e| e["event"] == "resume" && e["pending"].is_u64()), "the pick was pending");
    replay_exits_zero(&trace);
    // Started once more, it finds the task finished and takes nothing up.
    drop(server);
    let server = super::Server::start_with_env("scripted", &["--trace-dir", dir], &[]);
    let (_, list) = server.request("GET", "/tasks", None, &[]);
    assert_eq!(list.trim(), "[]", "{list}");
}

#[test]
fn a_second_ctrl_c_cuts_off_the_motion_and_the_run_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let trace = dir.path().join("run.jsonl");
    let child = scripted_run(&trace)
        .env("LIGHTPLANNER_SIM_REALTIME", "1")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    loop {
        assert!(started.elapsed().as_secs() < 60, "no motion began");
        let text = std::fs::read_to_string(&trace).unwrap_or_default();
        let last = text.lines().next_back().and_then(|l| serde_json::from_str::<Value>(l).ok());
        if last.is_some_and(|e| e["event"] == "intent" && e["skill"] == "pick") {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    for _ in 0..2 {
        let pid = child.id().to_string();
        assert!(std::process::Command::new("kill").args(["-INT", &pid]).status().unwrap().success());
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let out = child.wait_with_output().unwrap();
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {:?}", out.stdout));
    assert_eq!(summary["end"], "e-stopped", "{summary}");
    let journal = events(&std::fs::read_to_string(&trace).unwrap());
    assert!(journal.iter().any(|e| e["event"] == "interrupted" && e["skill"] == "pick"), "{journal:?}");
    assert_eq!(resume(&trace)["success"], true);
    assert!(journal_faults(&events(&std::fs::read_to_string(&trace).unwrap())).is_empty());
}

#[test]
fn with_approve_the_operator_decides_after_an_interrupted_action_before_anything_moves() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole.jsonl");
    assert_eq!(run(&mut scripted_run(&whole)).0, 0);
    let text = std::fs::read_to_string(&whole).unwrap();
    // Cut right after the pick's intent: the pick is pending.
    let cut = text.lines().position(|l| l.contains("\"event\":\"intent\"")).unwrap() + 1;
    let kept: String = text.lines().take(cut).map(|l| format!("{l}\n")).collect();
    for (answers, success) in [("s\n", false), ("y\ny\ny\ny\n", true)] {
        let trace = dir.path().join(format!("answer-{}.jsonl", answers.len()));
        std::fs::write(&trace, &kept).unwrap();
        let mut child = resume_cmd(&trace)
            .arg("--approve")
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        use std::io::Write;
        child.stdin.take().unwrap().write_all(answers.as_bytes()).unwrap();
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("was cut off before it finished"), "the operator is told: {stderr}");
        let summary: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {stderr}"));
        assert_eq!(summary["success"], success, "{answers:?}: {summary}");
        let journal = events(&std::fs::read_to_string(&trace).unwrap());
        let resumed = journal.iter().position(|e| e["event"] == "resume").unwrap();
        let after: Vec<&str> = journal[resumed..].iter().map(|e| e["event"].as_str().unwrap()).collect();
        if !success {
            // Stopped before anything moved: the outcome, the host's detection, the end.
            assert!(!after.contains(&"intent"), "{after:?}");
            assert_eq!(summary["end"], "stopped");
        }
    }
}
