//! The benchmark: the judge's SR / CR rules on hand-made episodes, the shipped suites' shape
//! (30 tasks in six cells of five; an unseen split of chain length 8 whose action orders the
//! main suite never uses), the scripted planner at 100 / 100 through the real skill path, and
//! resuming an interrupted run.

use lightplanner::eval::judge::{ExecutedStep, judge};
use lightplanner::eval::{Suite, builtin_suites};
use lightplanner::goal::{self, Predicate};
use lightplanner::planner::EndReason;
use lightplanner::task::{HorizonClass, Task, TaskCategory};
use lightplanner_sim::EventKind;
use serde_json::Value;
use std::collections::HashSet;
use std::process::Command;

fn task(name: &str) -> Task {
    Suite::load("lightplan-sim").unwrap().tasks.into_iter().find(|t| t.name() == name).unwrap()
}

fn step(n: usize, skill: &str, success: bool, events: Vec<EventKind>) -> ExecutedStep {
    let query = (skill == "2dDetection").then(|| "block".to_string());
    let role = lightplanner::task::Task::load("stack-red-on-blue").unwrap().skills.role(skill);
    ExecutedStep { step: n, skill: skill.into(), role, query, success, events }
}

fn picked(o: &str) -> EventKind {
    EventKind::Picked { object: o.into(), carried: vec![] }
}

fn placed(o: &str, on: &str) -> EventKind {
    EventKind::Placed { object: o.into(), on: Some(on.into()), inside: None }
}

/// "Put the blue block on the red block, then the green block on the plate": a chain of 6.
const SIX: &str = "blue-on-red-green-on-plate";

#[test]
fn a_failure_at_the_fourth_action_of_six_gives_cr_one_half() {
    let steps = [
        step(1, "2dDetection", true, vec![]),
        step(2, "pick", true, vec![picked("blue_block")]),
        step(3, "put", true, vec![placed("blue_block", "red_block")]),
        step(4, "pick", false, vec![EventKind::GraspMissed { nearest: None, distance: None }]),
    ];
    let v = judge(&task(SIX), &steps, EndReason::StepLimit, None);
    assert!(!v.success);
    assert_eq!((v.completed, v.length), (3, 6));
    assert_eq!(v.completion_rate, 0.5);
    let failure = v.failure.unwrap();
    assert_eq!((failure.step, failure.kind.as_str()), (4, "failed-action"));
}

#[test]
fn an_action_reached_without_its_detection_counts_the_detection_too() {
    // The plan detects the plate before putting the green block there; the planner reused the
    // first detection. Everything reached, then the step budget ran out: CR 6/6 but no success.
    let steps = [
        step(1, "2dDetection", true, vec![]),
        step(2, "pick", true, vec![picked("blue_block")]),
        step(3, "put", true, vec![placed("blue_block", "red_block")]),
        step(4, "pick", true, vec![picked("green_block")]),
        step(5, "put", true, vec![placed("green_block", "plate")]),
    ];
    let v = judge(&task(SIX), &steps, EndReason::StepLimit, None);
    assert_eq!(v.completed, 6);
    assert!(!v.success, "no taskFinish: the episode ended without the goal");
    assert_eq!(v.failure.unwrap().kind, "step-limit");
}

#[test]
fn grasping_an_object_the_task_never_picks_is_a_failure() {
    let steps = [step(1, "2dDetection", true, vec![]), step(2, "pick", true, vec![picked("yellow_block")])];
    let v = judge(&task(SIX), &steps, EndReason::StepLimit, None);
    assert_eq!(v.completed, 1);
    assert_eq!(v.failure.unwrap().kind, "wrong-object");
}

#[test]
fn a_placement_the_task_never_asks_for_is_a_failure() {
    let steps = [
        step(1, "2dDetection", true, vec![]),
        step(2, "pick", true, vec![picked("blue_block")]),
        step(3, "put", true, vec![placed("blue_block", "plate")]),
    ];
    let v = judge(&task(SIX), &steps, EndReason::StepLimit, None);
    assert_eq!(v.completed, 2);
    assert_eq!(v.failure.unwrap().kind, "wrong-placement");
}

#[test]
fn an_empty_detection_and_a_rejected_action_are_not_failures() {
    // Rejected actions never reach the judge (they did not execute); an empty detection is an
    // executed step without success and without effect.
    let t = task("pick-up-blue-block");
    let steps = [
        step(1, "2dDetection", false, vec![]),
        step(2, "2dDetection", true, vec![]),
        step(3, "pick", true, vec![picked("blue_block")]),
        step(4, "taskFinish", true, vec![]),
    ];
    let goal = goal::GoalReport { checks: vec![] };
    let v = judge(&t, &steps, EndReason::Finished, Some(&goal));
    assert!(v.success, "{v:?}");
    assert_eq!(v.completion_rate, 1.0);
}

#[test]
fn finishing_before_the_goal_holds_is_a_failure() {
    let t = task("pick-up-blue-block");
    let steps = [step(1, "2dDetection", true, vec![]), step(2, "taskFinish", true, vec![])];
    let unmet = goal::GoalReport {
        checks: vec![goal::Check {
            predicate: Predicate::Holding(Some("blue_block".into())),
            holds: false,
            reason: "the gripper is empty".into(),
        }],
    };
    let v = judge(&t, &steps, EndReason::Finished, Some(&unmet));
    assert!(!v.success);
    assert_eq!((v.completed, v.failure.unwrap().kind.as_str()), (1, "early-finish"));
}

fn orders(suite: &Suite) -> HashSet<Vec<String>> {
    suite
        .tasks
        .iter()
        .map(|t| t.spec.plan.iter().filter(|p| p.skill != "taskFinish").map(|p| p.skill.clone()).collect())
        .collect()
}

#[test]
fn the_main_suite_has_five_tasks_in_each_cell_and_uses_every_skill() {
    assert!(builtin_suites().contains(&"lightplan-sim".to_string()), "{:?}", builtin_suites());
    let suite = Suite::load("lightplan-sim").unwrap();
    assert_eq!(suite.tasks.len(), 30);
    for c in [TaskCategory::Simple, TaskCategory::Dynamic] {
        for h in [HorizonClass::Short, HorizonClass::Medium, HorizonClass::Long] {
            let n = suite.tasks.iter().filter(|t| t.spec.category == c && t.horizon_class() == h).count();
            assert_eq!(n, 5, "{c:?} {h:?}");
        }
    }
    let used: HashSet<&str> = suite.tasks.iter().flat_map(|t| t.spec.plan.iter().map(|p| p.skill.as_str())).collect();
    for skill in ["2dDetection", "pick", "put", "open", "close", "pushButton", "wipe", "taskFinish"] {
        assert!(used.contains(skill), "no task uses {skill}");
    }
    for t in &suite.tasks {
        assert!((2..=8).contains(&t.length()), "{} has a chain of {}", t.name(), t.length());
    }
}

#[test]
fn the_unseen_split_has_ten_new_action_orders_of_length_eight() {
    let main = orders(&Suite::load("lightplan-sim").unwrap());
    let unseen = Suite::load("lightplan-sim-unseen").unwrap();
    assert_eq!(unseen.tasks.len(), 10);
    for t in &unseen.tasks {
        assert_eq!(t.length(), 8, "{}", t.name());
    }
    let new = orders(&unseen);
    assert_eq!(new.len(), 10, "ten distinct action orders");
    assert!(new.is_disjoint(&main), "an unseen action order also appears in the main suite");
}

fn eval(args: &[&str], out: &std::path::Path) -> (Option<i32>, Value, String) {
    let output = Command::new(env!("CARGO_BIN_EXE_lightplanner"))
        .arg("eval")
        .args(args)
        .arg("--out")
        .arg(out)
        .arg("--json")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout).to_string();
    let stderr = String::from_utf8_lossy(&output.stderr).to_string();
    let json = serde_json::from_str(stdout.trim()).unwrap_or(Value::Null);
    (output.status.code(), json, stderr)
}

#[test]
fn the_scripted_planner_scores_100_in_every_cell() {
    let dir = tempfile::tempdir().unwrap();
    let (code, json, stderr) = eval(&["--suite", "lightplan-sim", "--model", "scripted"], dir.path());
    assert_eq!(code, Some(0), "{stderr}");
    let report = &json["report"];
    assert_eq!(report["overall"]["episodes"], 90);
    for (_, row) in report["cells"].as_array().unwrap().iter().map(|c| (c[0].clone(), c[1].clone())) {
        for cell in row.as_array().unwrap() {
            assert_eq!(cell[1]["sr"], 100.0, "{cell}");
            assert_eq!(cell[1]["cr"], 100.0, "{cell}");
        }
    }
    for file in ["summary.json", "sr_cr.svg", "step_time.svg", "config.json"] {
        assert!(dir.path().join(file).is_file(), "{file} was not written");
    }
    assert_eq!(std::fs::read_dir(dir.path().join("traces")).unwrap().count(), 90);
}

#[test]
fn an_interrupted_run_resumes_where_it_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let args = ["--model", "scripted", "--tasks", "pick-up-blue-block,red-block-in-bowl", "--trials", "2"];
    let (code, first, _) = eval(&args, dir.path());
    assert_eq!(code, Some(0));
    // Lose one finished episode, as if the run had been stopped before it.
    std::fs::remove_file(dir.path().join("episodes/red-block-in-bowl.seed2.json")).unwrap();
    // A kept episode's process peaked higher than this one will: the report must say so.
    let kept = dir.path().join("episodes/pick-up-blue-block.seed1.json");
    let mut episode: Value = serde_json::from_slice(&std::fs::read(&kept).unwrap()).unwrap();
    assert!(episode["peak_rss_mib"].as_f64().is_some_and(|m| m > 0.0), "{episode}");
    episode["peak_rss_mib"] = 123_456.0.into();
    std::fs::write(&kept, serde_json::to_vec(&episode).unwrap()).unwrap();
    let (code, second, stderr) = eval(&args, dir.path());
    assert_eq!(code, Some(0));
    assert!(stderr.contains("(3 from an earlier run)"), "{stderr}");
    assert_eq!(first["report"]["overall"], second["report"]["overall"]);
    assert_eq!(second["report"]["peak_rss_mib"], 123_456.0, "peak RSS of the resumed episodes");
    // Other options on the same folder are refused rather than mixed in.
    let (code, _, stderr) = eval(&["--model", "scripted", "--tasks", "pick-up-blue-block"], dir.path());
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("another configuration"), "{stderr}");
    // A setting that changes only the speed is not another configuration: another drafter
    // takes the same run up.
    let plain: Vec<&str> = args.iter().copied().chain(["--draft", "off"]).collect();
    let (code, third, stderr) = eval(&plain, dir.path());
    assert_eq!(code, Some(0), "{stderr}");
    assert!(stderr.contains("(4 from an earlier run)"), "{stderr}");
    assert_eq!(first["report"]["overall"], third["report"]["overall"]);
}

#[test]
fn the_oracle_solves_every_suite_at_seeds_0_to_3() {
    let suites = lightplanner::eval::builtin_suites();
    assert_eq!(suites, ["lightplan-sim", "lightplan-sim-unseen", "mobile", "outside-bank"]);
    for suite in suites {
        let dir = tempfile::tempdir().unwrap();
        let robot = if suite == "mobile" { "mobile-manipulator" } else { "ur3-tabletop" };
        let args = ["--suite", &suite, "--model", "scripted", "--seeds", "0,1,2,3", "--robot", robot];
        let (code, json, stderr) = eval(&args, dir.path());
        assert_eq!(code, Some(0), "{suite}: {stderr}");
        let overall = &json["report"]["overall"];
        assert_eq!(overall["sr"], 100.0, "{suite}: {overall}");
        assert_eq!(json["report"]["refusals"], 0, "{suite}: the oracle made an infeasible call");
        assert!(overall["episodes"].as_u64().unwrap() >= 4 * 3, "{suite}: {overall}");
    }
}
