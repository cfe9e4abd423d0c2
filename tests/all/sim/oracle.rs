//! The scripted oracle through the real skill path: every shipped task solved at seed 0 and
//! under perturbation, the goal checker agreeing; the step function's re-detection and
//! give-up rules; the same seed giving the same trace.

use super::shipped;
use lightplanner::Outcome;
use lightplanner::memory::StepRecord;
use lightplanner::oracle::{self, Decision, GroundTruth, MAX_REDETECTIONS, next_action};
use lightplanner::outcome::Status;
use lightplanner::task::Task;
use lightplanner_sim::World;
use serde_json::{Value, json};

const ROBOT: &str = "ur3-tabletop";

fn assert_solved(task: &Task, seed: u64) -> oracle::Run {
    let run = oracle::solve(task, seed, ROBOT).unwrap_or_else(|e| panic!("{} seed {seed}: {e}", task.name()));
    let failed: Vec<String> = run.goal.failed().map(|c| format!("{}: {}", c.predicate, c.reason)).collect();
    assert!(
        run.success(),
        "{} seed {seed}: stuck {:?}, failed {failed:?}\n{}",
        task.name(),
        run.stuck,
        serde_json::to_string_pretty(&run.steps).unwrap()
    );
    assert!(run.steps.iter().all(|t| t.outcome.is_success() || t.skill() == Some("2dDetection")), "{}", task.name());
    assert_eq!(run.steps.last().and_then(|t| t.skill()), Some("taskFinish"));
    assert!(run.steps.len() <= task.spec.horizon, "{}: {} calls", task.name(), run.steps.len());
    run
}

#[test]
fn every_shipped_task_is_solved_at_seed_0_exactly_as_planned() {
    for task in shipped() {
        let run = assert_solved(&task, 0);
        let called: Vec<&str> = run.steps.iter().filter_map(|t| t.skill()).collect();
        let planned: Vec<&str> = task.spec.plan.iter().map(|s| s.skill.as_str()).collect();
        assert_eq!(called, planned, "{}: no noise, no re-detection", task.name());
    }
}

#[test]
fn every_shipped_task_is_solved_under_perturbation() {
    let mut redetections = 0;
    for seed in 1..=3 {
        for task in shipped() {
            let run = assert_solved(&task, seed);
            assert_eq!(run.steps.len(), task.spec.plan.len() + run.redetections, "{}", task.name());
            redetections += run.redetections;
        }
    }
    assert!(redetections > 0, "seeds 1..=3 should miss a detection somewhere and re-detect");
}

#[test]
fn the_same_seed_gives_the_same_trace() {
    for task in shipped() {
        let a = oracle::solve(&task, 2, ROBOT).unwrap();
        let b = oracle::solve(&task, 2, ROBOT).unwrap();
        assert_eq!(a.steps, b.steps, "{}", task.name());
        assert_eq!(a.goal, b.goal);
    }
}

#[test]
fn the_goal_checker_disagrees_with_a_plan_that_misses_the_goal() {
    let mut task = Task::load("stack-red-on-blue").unwrap();
    task.spec.goal = serde_json::from_value(json!([{"on": ["red_block", "green_block"]}, {"holding": null}])).unwrap();
    let run = oracle::solve(&task, 0, ROBOT).unwrap();
    assert!(run.completed && run.stuck.is_none());
    assert!(!run.success());
    let failed: Vec<String> = run.goal.failed().map(|c| c.reason.clone()).collect();
    assert_eq!(failed, ["red_block rests on blue_block"]);
}

// --- the step function on its own, with the world as ground truth ------------------------

fn world(task: &Task) -> World {
    World::new(&task.scene, 0).unwrap()
}

fn turn(skill: &str, args: Value, status: Status, result: Option<Value>) -> StepRecord {
    let outcome = Outcome { skill: skill.into(), status, result, feedback: None, cause: None, violations: vec![] };
    StepRecord::call(0, skill, args, outcome)
}

fn detection(w: &World, query: &str, keep: impl Fn(&str) -> bool) -> StepRecord {
    let found: Vec<Value> = w
        .detect_ground_truth(query)
        .into_iter()
        .filter(|d| keep(&d.label))
        .map(|d| json!({"label": d.label, "box": d.bbox.map(|v| v as i64), "score": d.score}))
        .collect();
    if found.is_empty() {
        return turn("2dDetection", json!({"object": query}), Status::Failed, None);
    }
    turn("2dDetection", json!({"object": query}), Status::Success, Some(Value::Array(found)))
}

fn act(decision: Decision) -> oracle::Action {
    match decision {
        Decision::Act(a) => a,
        Decision::Done => panic!("expected an action"),
    }
}

#[test]
fn the_first_decision_is_the_plans_detection() {
    let task = Task::load("stack-red-on-blue").unwrap();
    let a = act(next_action(&task, &[], &world(&task)).unwrap());
    assert_eq!((a.skill.as_str(), a.args, a.step, a.redetect), ("2dDetection", json!({"object": "block"}), 0, false));
}

#[test]
fn an_action_takes_the_box_of_its_target_from_the_detection() {
    let task = Task::load("stack-red-on-blue").unwrap();
    let w = world(&task);
    let history = [detection(&w, "block", |_| true)];
    let a = act(next_action(&task, &history, &w).unwrap());
    assert_eq!(a.skill, "pick");
    assert_eq!(a.args["object"], "red block");
    let bbox: Vec<f64> = a.args["box"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(w.owner([bbox[0], bbox[1], bbox[2], bbox[3]]).as_deref(), Some("red_block"));
}

#[test]
fn a_detection_that_missed_the_target_is_repeated_then_given_up() {
    let task = Task::load("stack-red-on-blue").unwrap();
    let w = world(&task);
    let mut history = vec![detection(&w, "block", |l| l != "red block")];
    for _ in 0..MAX_REDETECTIONS {
        let a = act(next_action(&task, &history, &w).unwrap());
        assert_eq!((a.skill.as_str(), a.step, a.redetect), ("2dDetection", 1, true));
        // Not "block" again at once (the step grammar refuses it): the target's label.
        assert_eq!(a.args, json!({"object": "red block"}));
        history.push(detection(&w, "block", |l| l != "red block"));
    }
    let stuck = next_action(&task, &history, &w).unwrap_err();
    assert_eq!(stuck.step, 1);
    assert!(stuck.reason.contains("no detection found 'red block' (red_block)"), "{stuck}");
    // One good detection in time is enough.
    history.truncate(2);
    history.push(detection(&w, "block", |_| true));
    assert_eq!(act(next_action(&task, &history, &w).unwrap()).skill, "pick");
}

#[test]
fn a_box_that_is_not_the_target_is_not_used() {
    let task = Task::load("stack-red-on-blue").unwrap();
    let w = world(&task);
    // The detection claims "red block" for the blue block's box (a false positive).
    let blue = w.detect_ground_truth("blue block")[0].bbox.map(|v| v as i64);
    let fake = turn(
        "2dDetection",
        json!({"object": "block"}),
        Status::Success,
        Some(json!([{"label": "red block", "box": blue, "score": 0.6}])),
    );
    let a = act(next_action(&task, &[fake], &w).unwrap());
    assert!(a.redetect && a.skill == "2dDetection", "{a:?}");
}

#[test]
fn a_failed_action_is_retried_after_a_new_detection_once_and_a_second_failure_stops_the_oracle() {
    let task = Task::load("stack-red-on-blue").unwrap();
    let w = world(&task);
    let mut history = vec![detection(&w, "block", |_| true), turn("pick", json!({}), Status::Failed, None)];
    let again = act(next_action(&task, &history, &w).unwrap());
    assert!(again.redetect && again.skill == "2dDetection" && again.args["object"] == "block", "{again:?}");
    history.push(detection(&w, "block", |_| true));
    assert_eq!(act(next_action(&task, &history, &w).unwrap()).skill, "pick", "the retry");
    history.push(turn("pick", json!({}), Status::Failed, None));
    let stuck = next_action(&task, &history, &w).unwrap_err();
    assert_eq!((stuck.step, stuck.skill.as_str()), (1, "pick"));
}

#[test]
fn a_finished_history_is_done() {
    let task = Task::load("pick-largest-block").unwrap();
    let run = oracle::solve(&task, 0, ROBOT).unwrap();
    let w = world(&task);
    assert_eq!(next_action(&task, &run.steps, &w).unwrap(), Decision::Done);
    let decisions = run.decisions();
    assert_eq!(decisions.len(), 3);
    assert_eq!(decisions[1].0, "pick");
    assert_eq!(decisions[1].1["object"], "yellow block");
}
