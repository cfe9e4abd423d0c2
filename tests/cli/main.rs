//! The `lightplanner` binary as a user runs it: exit codes, output formats, and the checks
//! the issues name (`check` on the repo and on a drifted copy, `skills`, `call`).

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lightplanner"));
    cmd.env_remove("LIGHTPLANNER_LOG");
    cmd
}

fn repo_root() -> PathBuf {
    // At run time (cargo sets it for the test process): a binary reused from a checkout elsewhere
    // sharing the target directory must still read this checkout.
    let manifest =
        std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from);
    manifest.parent().unwrap().to_path_buf()
}

fn run(cmd: &mut Command) -> (i32, String, String) {
    let Output { status, stdout, stderr } = cmd.output().expect("run lightplanner");
    (status.code().unwrap_or(-1), String::from_utf8_lossy(&stdout).into(), String::from_utf8_lossy(&stderr).into())
}

fn json_lines(stdout: &str) -> Vec<Value> {
    stdout.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}"))).collect()
}

/// A copy of the repository's catalog folders (what `check` reads) in a temp folder.
fn repo_copy() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for sub in ["schemas", "robots", "plugins"] {
        copy_tree(&repo_root().join(sub), &dir.path().join(sub));
    }
    dir
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap().flatten() {
        let path = entry.path();
        let name = entry.file_name();
        if path.is_dir() {
            if name != "target" && name != "src" {
                copy_tree(&path, &to.join(name));
            }
        } else {
            std::fs::copy(&path, to.join(name)).unwrap();
        }
    }
}

#[test]
fn check_passes_on_the_repository() {
    let (code, stdout, stderr) = run(bin().arg("check").current_dir(repo_root()));
    assert_eq!(code, 0, "stdout:\n{stdout}\nstderr:\n{stderr}");
    assert!(stderr.contains(": ok"), "{stderr}");
}

#[test]
fn check_fails_on_a_copy_with_one_schema_edited() {
    let copy = repo_copy();
    let pick = copy.path().join("schemas/skills/pick.json");
    let text = std::fs::read_to_string(&pick).unwrap();
    std::fs::write(&pick, text.replace("\"maxItems\": 4", "\"maxItems\": 5")).unwrap();
    let (code, stdout, _) = run(bin().arg("check").current_dir(copy.path()));
    assert_eq!(code, 1, "{stdout}");
    let line = stdout.lines().find(|l| l.contains("pick.json")).unwrap_or_else(|| panic!("{stdout}"));
    assert!(
        line.contains("schemas/skills/pick.json: /parameters: differs from the schema the component derives"),
        "{line}"
    );

    let (code, stdout, _) = run(bin().args(["check", "--json"]).current_dir(copy.path()));
    assert_eq!(code, 1);
    let report: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(report["ok"], false);
    assert!(report["problems"].as_array().unwrap().iter().any(|p| p["field"] == "/parameters"));
}

#[test]
fn check_fails_on_a_skill_the_component_does_not_export() {
    let copy = repo_copy();
    let manifest = copy.path().join("plugins/tabletop/pack.toml");
    let text = std::fs::read_to_string(&manifest).unwrap();
    let pick = std::fs::read_to_string(copy.path().join("schemas/skills/pick.json")).unwrap();
    std::fs::write(copy.path().join("schemas/skills/teleport.json"), pick.replace("\"pick\"", "\"teleport\"")).unwrap();
    std::fs::write(&manifest, format!("{text}teleport = \"../../schemas/skills/teleport.json\"\n")).unwrap();
    let (code, stdout, _) = run(bin().arg("check").current_dir(copy.path()));
    assert_eq!(code, 1, "{stdout}");
    assert!(stdout.contains("skills.teleport: listed in pack.toml but the component does not export it"), "{stdout}");
}

#[test]
fn check_fails_on_a_schema_that_is_not_a_function_object() {
    let copy = repo_copy();
    std::fs::write(copy.path().join("schemas/skills/bad.json"), r#"{"name": "bad", "parameters": {"type": "object"}}"#)
        .unwrap();
    let (code, stdout, _) = run(bin().arg("check").current_dir(copy.path()));
    assert_eq!(code, 1, "{stdout}");
    assert!(stdout.contains("bad.json: -: \"description\" is a required property"), "{stdout}");
}

#[test]
fn skills_prints_the_eight_tabletop_functions_from_any_folder() {
    let elsewhere = tempfile::tempdir().unwrap();
    let (code, stdout, stderr) = run(bin().args(["skills", "--robot", "ur3-tabletop"]).current_dir(elsewhere.path()));
    assert_eq!(code, 0, "{stderr}");
    let tools: Value = serde_json::from_str(&stdout).unwrap();
    let names: Vec<&str> = tools.as_array().unwrap().iter().map(|t| t["function"]["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["2dDetection", "pick", "put", "open", "close", "pushButton", "wipe", "taskFinish"]);
}

/// A call that must be refused: failed outcome naming the violation, exit 1, world untouched.
fn assert_call_refused(args: &str, expected: &str) {
    let (code, stdout, stderr) = run(bin().args(["call", "--robot", "ur3-tabletop", "--state", "pick", args]));
    assert_eq!(code, 1, "stdout:\n{stdout}\nstderr:\n{stderr}");
    let lines = json_lines(&stdout);
    assert_eq!(lines[0]["status"], "failed");
    assert_eq!(lines[0]["cause"], "invalid-args");
    let feedback = lines[0]["feedback"].as_str().unwrap();
    assert!(feedback.contains(expected), "{feedback}");
    let state = &lines[1]["state"];
    assert_eq!(state["events"].as_array().unwrap().len(), 0, "the world changed: {state}");
    assert_eq!(state["arm"]["z"].as_f64(), Some(0.40), "the arm moved: {}", state["arm"]);
}

#[test]
fn call_refuses_a_box_of_three_numbers() {
    assert_call_refused(
        r#"{"object": "red block", "box": [100, 20, 205]}"#,
        "/box: [100,20,205] has less than 4 items",
    );
}

#[test]
fn call_refuses_a_string_box() {
    assert_call_refused(r#"{"object": "red block", "box": "[100, 20, 205, 125]"}"#, "is not of type \"array\"");
}

#[test]
fn call_refuses_an_unknown_field() {
    assert_call_refused(r#"{"object": "red block", "box": [100, 20, 205, 125], "speed": 9}"#, "'speed' was unexpected");
}

#[test]
fn call_usage_errors_exit_2() {
    let (code, _, stderr) = run(bin().args(["call", "teleport", "{}"]));
    assert_eq!(code, 2);
    assert!(stderr.contains("no skill named 'teleport'"), "{stderr}");
    let (code, _, stderr) = run(bin().args(["call", "--robot", "hal-9000", "pick", "{}"]));
    assert_eq!(code, 2);
    assert!(stderr.contains("unknown robot 'hal-9000'"), "{stderr}");
    let (code, _, stderr) = run(bin().args(["call", "pick", "{not json"]));
    assert_eq!(code, 2);
    assert!(stderr.contains("not JSON"), "{stderr}");
}

#[test]
fn detect_pick_put_moves_the_right_block_into_the_bowl() {
    let (code, stdout, stderr) = run(bin().args(["call", "2dDetection", r#"{"object": "red block"}"#]));
    assert_eq!(code, 0, "{stderr}");
    let red = json_lines(&stdout)[0]["result"][0]["box"].clone();
    let (_, stdout, _) = run(bin().args(["call", "2dDetection", r#"{"object": "bowl"}"#]));
    let bowl = json_lines(&stdout)[0]["result"][0]["box"].clone();
    let pick = serde_json::json!({"object": "red block", "box": red}).to_string();
    let put = serde_json::json!({"object1": "red block", "object2": "bowl", "box": bowl}).to_string();
    let (code, stdout, stderr) = run(bin().args(["call", "--state", "pick", &pick, "put", &put]));
    assert_eq!(code, 0, "stdout:\n{stdout}\nstderr:\n{stderr}");
    let lines = json_lines(&stdout);
    let objects = lines[2]["state"]["objects"].as_array().unwrap();
    let red = objects.iter().find(|o| o["id"] == "red_block").unwrap();
    assert_eq!(red["inside"], "bowl", "{red}");
    let others_moved = objects.iter().filter(|o| o["id"] != "red_block").any(|o| o["inside"] == "bowl");
    assert!(!others_moved);
}

#[test]
fn run_scripted_prints_only_json_with_json_and_the_trace_replays() {
    let dir = tempfile::tempdir().unwrap();
    let trace = dir.path().join("run.jsonl");
    let (code, stdout, stderr) = run(bin()
        .current_dir(dir.path())
        .args(["run", "--task", "stack-red-on-blue", "--model", "scripted", "--seed", "1", "--json", "--trace"])
        .arg(&trace));
    assert_eq!(code, 0, "{stderr}");
    let summary = json_lines(&stdout);
    assert_eq!(summary.len(), 1, "stdout must hold only the summary: {stdout}");
    assert_eq!(summary[0]["success"], true);
    assert!(stderr.contains("[action]"), "the reasoning streams to stderr: {stderr}");
    let (code, stdout, _) = run(bin().args(["replay", "--json"]).arg(&trace));
    assert_eq!(code, 0, "{stdout}");
    assert_eq!(json_lines(&stdout)[0]["same"], true);
    // The model outputs replay into the same run.
    let spec = format!("replay:{}", trace.display());
    let (code, stdout, stderr) =
        run(bin().args(["run", "--task", "stack-red-on-blue", "--seed", "1", "--json", "--model", &spec]));
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(json_lines(&stdout)[0]["steps"], summary[0]["steps"]);
}

#[test]
fn run_exits_1_when_the_goal_is_not_met_and_2_for_bad_usage() {
    let (code, stdout, _) =
        run(bin().args(["run", "--task", "sort-by-size", "--model", "scripted", "--max-steps", "2"]));
    assert_eq!(code, 1, "{stdout}");
    assert!(stdout.contains("FAILED"), "{stdout}");
    let (code, _, stderr) = run(bin().args(["run", "--task", "no-such-task"]));
    assert_eq!(code, 2);
    assert!(stderr.contains("no-such-task"), "{stderr}");
    let (code, _, stderr) = run(bin().args([
        "run",
        "--task",
        "Put the red block in the bowl.",
        "--scene",
        "blocks-basic",
        "--model",
        "scripted",
    ]));
    assert_eq!(code, 2, "scripted needs a plan");
    assert!(stderr.contains("reference plan"), "{stderr}");
    let (code, _, stderr) = run(bin().args(["run", "--task", "stack-red-on-blue", "--model", "gpt"]));
    assert_eq!(code, 2);
    assert!(stderr.contains("expected scripted"), "{stderr}");
}

#[test]
fn approve_no_skips_the_action_and_stop_ends_the_run() {
    use std::io::Write as _;
    let mut child = bin()
        .args(["run", "--task", "pick-largest-block", "--model", "scripted", "--approve", "--json"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The detection needs no approval; the pick is declined, the retried pick stops the run.
    child.stdin.take().unwrap().write_all(b"n\ns\n").unwrap();
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    let summary = &json_lines(&stdout)[0];
    assert_eq!(summary["end"], "stopped");
    assert_eq!(summary["actions"], 1, "only the detection ran: {summary}");
}
