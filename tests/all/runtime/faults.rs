//! Misbehaving skills and backends are contained: each fault is a failed outcome with its
//! stable cause token, the arm is stopped where it must be, and the next call works
//! (docs/reliability.md rows 1-6 and 10).

use crate::runtime::common::{FixtureRepo, MISBEHAVE_SKILLS, quick_limits};
use lightplanner::capability::mock::{Fault, arm_moved};
use lightplanner::runtime::Limits;
use lightplanner::{Cause, Outcome, Robot, Status};
use serde_json::json;
use std::time::{Duration, Instant};

const ALL_GRANTS: &[&str] = &["perception", "arm", "evaluator", "log"];

fn repo(limits: Limits) -> FixtureRepo {
    FixtureRepo::new(MISBEHAVE_SKILLS, ALL_GRANTS, limits)
}

fn call(robot: &Robot, skill: &str) -> Outcome {
    robot.call(skill, &json!({})).unwrap()
}

/// After any fault the next call gets a fresh instance and works.
fn assert_next_call_works(robot: &Robot) {
    let outcome = call(robot, "look");
    assert_eq!(outcome.status, Status::Success, "the call after a fault failed: {outcome:?}");
}

#[test]
fn a_trap_is_contained() {
    let repo = repo(quick_limits());
    let (robot, probe) = repo.robot(Fault::None);
    let outcome = call(&robot, "trap");
    assert_eq!(outcome.cause, Some(Cause::Trap), "{outcome:?}");
    assert_eq!(outcome.status, Status::Failed);
    assert!(outcome.feedback.unwrap().contains("trapped"));
    assert!(probe.halted(), "the arm must be stopped after a trap");
    assert_next_call_works(&robot);
}

#[test]
fn an_infinite_loop_runs_out_of_fuel_at_the_same_point() {
    let repo = repo(quick_limits());
    let (robot, _) = repo.robot(Fault::None);
    let first = call(&robot, "spin");
    assert_eq!(first.cause, Some(Cause::Fuel), "{first:?}");
    let second = call(&robot, "spin");
    assert_eq!(first, second, "fuel exhaustion must be deterministic");
    assert_next_call_works(&robot);
}

#[test]
fn an_infinite_loop_without_a_fuel_limit_hits_the_deadline() {
    let limits = Limits { fuel: u64::MAX / 4, timeout_ms: 200, ..quick_limits() };
    let repo = repo(limits);
    let (robot, probe) = repo.robot(Fault::None);
    let start = Instant::now();
    let outcome = call(&robot, "spin");
    let took = start.elapsed();
    assert_eq!(outcome.cause, Some(Cause::Timeout), "{outcome:?}");
    // Within the deadline plus one epoch tick (and some scheduling slack on a loaded CI box).
    assert!(took < Duration::from_millis(200 + 5 + 300), "took {took:?}");
    assert!(probe.halted(), "the arm must be stopped after a timeout");
    assert_next_call_works(&robot);
}

#[test]
fn a_memory_bomb_hits_the_cap() {
    let repo = repo(quick_limits());
    let (robot, _) = repo.robot(Fault::None);
    let outcome = call(&robot, "bomb");
    assert_eq!(outcome.cause, Some(Cause::Oom), "{outcome:?}");
    assert_next_call_works(&robot);
}

#[test]
fn a_huge_output_is_discarded() {
    let repo = repo(quick_limits());
    let (robot, _) = repo.robot(Fault::None);
    let outcome = robot.call("huge", &json!({"bytes": 10_000_000})).unwrap();
    assert_eq!(outcome.cause, Some(Cause::InvalidOutput), "{:?}", outcome.feedback);
    assert!(outcome.feedback.unwrap().len() < 1000);
    // A huge output past the memory cap is an out-of-memory instead.
    let outcome = robot.call("huge", &json!({"bytes": 100_000_000})).unwrap();
    assert_eq!(outcome.cause, Some(Cause::Oom), "{:?}", outcome.feedback);
    let small = robot.call("huge", &json!({"bytes": 10})).unwrap();
    assert!(small.is_success(), "{small:?}");
}

#[test]
fn a_result_that_is_not_json_is_rejected() {
    let repo = repo(quick_limits());
    let (robot, _) = repo.robot(Fault::None);
    let outcome = call(&robot, "notJson");
    assert_eq!(outcome.cause, Some(Cause::InvalidOutput), "{outcome:?}");
    assert_eq!(outcome.result, None);
}

#[test]
fn a_nan_pose_never_reaches_the_arm() {
    let repo = repo(quick_limits());
    let (robot, probe) = repo.robot(Fault::None);
    let outcome = call(&robot, "nanPose");
    assert_eq!(outcome.cause, Some(Cause::Denied), "{outcome:?}");
    assert!(outcome.feedback.unwrap().contains("non-finite"));
    assert!(!arm_moved(&probe.commands()), "{:?}", probe.commands());
}

#[test]
fn a_denial_the_skill_hides_still_fails_the_call() {
    let repo = repo(quick_limits());
    let (robot, probe) = repo.robot(Fault::None);
    let outcome = call(&robot, "hideDenial");
    assert_eq!(outcome.status, Status::Failed, "the skill claimed success after a refused move");
    assert_eq!(outcome.cause, Some(Cause::Denied));
    assert!(outcome.feedback.unwrap().contains("outside"));
    assert!(!arm_moved(&probe.commands()));
}

#[test]
fn a_hung_backend_times_out_and_the_arm_is_halted() {
    let repo = repo(quick_limits());
    let (robot, probe) = repo.robot(Fault::HangOnMove);
    let start = Instant::now();
    let outcome = call(&robot, "move");
    assert_eq!(outcome.cause, Some(Cause::Timeout), "{outcome:?}");
    assert!(start.elapsed() < Duration::from_secs(2), "took {:?}", start.elapsed());
    assert!(probe.halted());
    // The backend stays unavailable: later commands fail fast instead of queueing behind it.
    let later = call(&robot, "look");
    assert_eq!(later.cause, Some(Cause::Backend), "{later:?}");
}

#[test]
fn a_backend_error_is_a_failed_outcome() {
    let repo = repo(quick_limits());
    let (robot, probe) = repo.robot(Fault::FailOnMove);
    let outcome = call(&robot, "move");
    assert_eq!(outcome.cause, Some(Cause::Backend), "{outcome:?}");
    assert!(outcome.feedback.unwrap().contains("connection reset"));
    assert!(probe.halted());
    assert_next_call_works(&robot);
}

#[test]
fn the_emergency_stop_cuts_off_a_running_skill_and_refuses_motion_until_released() {
    // Neither fuel nor the deadline would end this call for 20 s: only the e-stop can.
    let limits = Limits { fuel: u64::MAX / 4, timeout_ms: 20_000, ..quick_limits() };
    let repo = repo(limits);
    let (robot, _) = repo.robot(Fault::None);
    let estop = robot.estop();
    let presser = std::thread::spawn({
        let estop = estop.clone();
        move || {
            std::thread::sleep(Duration::from_millis(300));
            estop.press();
            Instant::now()
        }
    });
    let outcome = call(&robot, "spin");
    let ended = Instant::now();
    let pressed = presser.join().unwrap();
    assert_eq!(outcome.cause, Some(Cause::Interrupted), "{outcome:?}");
    // Within an epoch tick of the press (and scheduling slack on a loaded CI box).
    let after = ended.saturating_duration_since(pressed);
    assert!(after < Duration::from_millis(5 + 300), "cut off {after:?} after the press");
    let refused = call(&robot, "move");
    assert_eq!(refused.cause, Some(Cause::Interrupted), "a motion while the e-stop is pressed: {refused:?}");
    estop.release();
    assert_next_call_works(&robot);
}
