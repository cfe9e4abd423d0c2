//! The second robot, `mobile-manipulator`, as a user runs it: the scripted oracle solves every
//! mobile task through `run --robot mobile-manipulator`, judged by the goal checker, and the
//! arm's narrower envelope makes `moveTo` necessary where the issue says it is.

use super::{bin, json_lines, run};

const MOBILE_TASKS: &[&str] = &[
    "mobile/bring-red-cup-to-alice",
    "mobile/find-yellow-block-for-bowl",
    "mobile/follow-bob-with-green-block",
    "mobile/blue-cup-to-living-room-plate",
];

#[test]
fn the_shipped_mobile_tasks_are_the_ones_tested_here() {
    let mut shipped = lightplanner::task::mobile_tasks();
    shipped.sort();
    let mut tested: Vec<String> = MOBILE_TASKS.iter().map(|t| t.to_string()).collect();
    tested.sort();
    assert_eq!(shipped, tested);
}

#[test]
fn the_scripted_oracle_solves_every_mobile_task_through_run() {
    for task in MOBILE_TASKS {
        for seed in ["0", "1"] {
            let (code, stdout, stderr) = run(bin().args([
                "run",
                "--robot",
                "mobile-manipulator",
                "--model",
                "scripted",
                "--task",
                task,
                "--seed",
                seed,
                "--json",
            ]));
            assert_eq!(code, 0, "{task} seed {seed}:\n{stdout}\n{stderr}");
            let summary = json_lines(&stdout).pop().unwrap_or_else(|| panic!("{task}: no JSON summary"));
            assert_eq!(summary["success"], true, "{task} seed {seed}: {summary}");
        }
    }
}

#[test]
fn a_task_names_its_robot_so_run_needs_no_flag() {
    let (code, stdout, stderr) =
        run(bin().args(["run", "--model", "scripted", "--task", "mobile/follow-bob-with-green-block", "--json"]));
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    // Only the mobile robot has `faceRecognition` and `follow`: success means it was used.
    let summary = json_lines(&stdout).pop().unwrap();
    assert_eq!(summary["success"], true, "{summary}");
}

#[test]
fn the_side_cup_needs_move_to_before_pick() {
    let cup = |calls: &[&str]| {
        let mut cmd = bin();
        cmd.args(["call", "--robot", "mobile-manipulator", "navigation", r#"{"site": "kitchen"}"#]);
        cmd.args(calls);
        let (_, stdout, stderr) = run(&mut cmd);
        (json_lines(&stdout), stderr)
    };
    let (out, stderr) = cup(&["2dDetection", r#"{"object": "red cup"}"#]);
    let bbox = out[1]["result"][0]["box"].clone();
    assert!(bbox.is_array(), "{out:?} {stderr}");
    let pick = format!(r#"{{"object": "red cup", "box": {bbox}}}"#);
    let (out, _) = cup(&["pick", &pick]);
    assert_eq!(out[1]["status"], "failed");
    assert_eq!(out[1]["cause"], "denied", "outside the arm's sideways reach: {}", out[1]);
    let (out, stderr) = cup(&["moveTo", &pick, "2dDetection", r#"{"object": "red cup"}"#]);
    assert_eq!(out[1]["status"], "success", "{out:?} {stderr}");
    let again = format!(r#"{{"object": "red cup", "box": {}}}"#, out[2]["result"][0]["box"]);
    let (out, stderr) = cup(&["moveTo", &pick, "pick", &again]);
    assert_eq!(out[2]["status"], "success", "{out:?} {stderr}");
}

#[test]
fn the_tabletop_robot_has_no_base() {
    let (code, stdout, stderr) = run(bin().args(["call", "--robot", "ur3-tabletop", "navigation", r#"{"site": "x"}"#]));
    assert_eq!(code, 2, "{stdout}\n{stderr}");
    assert!(stderr.contains("navigation"), "{stderr}");
}
