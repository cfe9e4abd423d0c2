//! `tasks`, `oracle` and `render` as a user runs them, from a folder that is not the
//! repository (the shipped tasks and scenes are built in).

use crate::support::repo_root;
use serde_json::Value;
use std::process::Command;

fn bin(dir: &std::path::Path) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lightplanner"));
    cmd.env_remove("LIGHTPLANNER_LOG").current_dir(dir);
    cmd
}

fn run(cmd: &mut Command) -> (i32, String, String) {
    let out = cmd.output().expect("run lightplanner");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

#[test]
fn tasks_lists_the_shipped_tasks() {
    let dir = tempfile::tempdir().unwrap();
    let (code, stdout, stderr) = run(bin(dir.path()).args(["tasks", "--json"]));
    assert_eq!(code, 0, "{stderr}");
    let rows: Vec<Value> = serde_json::from_str(&stdout).unwrap();
    let row = rows.iter().find(|r| r["name"] == "stack-red-on-blue").expect("listed");
    assert_eq!(row["category"], "simple");
    assert_eq!(row["length"], 3);
    assert_eq!(row["class"], "short");
    let (code, stdout, _) = run(bin(dir.path()).arg("tasks"));
    assert_eq!(code, 0);
    assert!(stdout.contains("hidden-block-to-bowl") && stdout.contains("dynamic"), "{stdout}");
}

#[test]
fn oracle_solves_every_shipped_task_from_any_folder() {
    let dir = tempfile::tempdir().unwrap();
    let (code, stdout, stderr) = run(bin(dir.path()).args(["oracle", "--json"]));
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    let runs: Vec<Value> = stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(runs.len(), super::shipped().len());
    assert!(runs.iter().all(|r| r["success"] == true && r["goal"]["checks"].is_array()));
    let (code, stdout, _) = run(bin(dir.path()).args(["oracle", "wipe-coffee-stain", "--seed", "3"]));
    assert_eq!(code, 0);
    assert!(stdout.starts_with("ok"), "{stdout}");
}

#[test]
fn oracle_exits_1_when_the_goal_is_missed_and_2_for_unknown_tasks() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo_root().join("tasks/stack-red-on-blue.json")).unwrap();
    let mut task: Value = serde_json::from_str(&text).unwrap();
    task["name"] = "wrong-goal".into();
    task["goal"] = serde_json::json!([{"on": ["red_block", "yellow_block"]}]);
    std::fs::write(dir.path().join("wrong-goal.json"), task.to_string()).unwrap();
    let (code, stdout, _) = run(bin(dir.path()).args(["oracle", "wrong-goal.json"]));
    assert_eq!(code, 1, "{stdout}");
    assert!(stdout.contains("FAIL") && stdout.contains("not on(red_block, yellow_block)"), "{stdout}");
    let (code, _, stderr) = run(bin(dir.path()).args(["oracle", "no-such-task"]));
    assert_eq!(code, 2);
    assert!(stderr.contains("no-such-task"), "{stderr}");
}

/// Width and height from a PNG's IHDR chunk.
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    let be = |i: usize| u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    (be(16), be(20))
}

#[test]
fn render_draws_the_scene_and_its_boxes() {
    let dir = tempfile::tempdir().unwrap();
    let (code, stdout, stderr) =
        run(bin(dir.path()).args(["render", "--scene", "kitchen-drawer", "-o", "k.png", "--json"]));
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(png_size(&std::fs::read(dir.path().join("k.png")).unwrap()), (640, 480));
    let detections: Vec<Value> = serde_json::from_str(&stdout).unwrap();
    let labels: Vec<&str> = detections.iter().filter_map(|d| d["label"].as_str()).collect();
    for label in ["drawer", "drawer handle", "red button", "coffee stain", "green block", "blue block"] {
        assert!(labels.contains(&label), "{label} missing from {labels:?}");
    }
    let (code, _, stderr) =
        run(bin(dir.path()).args(["render", "--task-file", "unstack-onto-plate", "--seed", "2", "-o", "t.png"]));
    assert_eq!(code, 0, "{stderr}");
    assert!(dir.path().join("t.png").is_file());
    let (code, _, _) = run(bin(dir.path()).args(["render", "-o", "x.png"]));
    assert_eq!(code, 2, "a scene or a task is required");
}
