//! Every call is validated against its skill's schema before entering WASM; a violation is a
//! failed outcome listing each violation, and nothing reaches the arm.

use crate::runtime::common::tabletop;
use lightplanner::capability::mock::arm_moved;
use lightplanner::{Cause, Status};
use serde_json::json;

#[test]
fn a_valid_pick_runs_through_the_capabilities() {
    let (robot, probe) = tabletop();
    let outcome = robot.call("pick", &json!({"object": "red block", "box": [200, 200, 240, 240]})).unwrap();
    assert_eq!(outcome.status, Status::Success, "{outcome:?}");
    assert_eq!(outcome.cause, None);
    let commands = probe.commands();
    assert!(commands.iter().any(|c| c.starts_with("move_linear")), "{commands:?}");
    assert!(commands.contains(&"close_gripper".to_string()), "{commands:?}");
    assert_eq!(commands.last().map(String::as_str), Some("home"));
}

#[test]
fn a_detection_returns_every_box() {
    let (robot, _) = tabletop();
    let outcome = robot.call("2dDetection", &json!({"object": "block"})).unwrap();
    assert!(outcome.is_success(), "{outcome:?}");
    let boxes = outcome.result.unwrap();
    assert_eq!(boxes.as_array().unwrap().len(), 2);
    assert_eq!(boxes[0]["box"], json!([200, 200, 240, 240]));
    let empty = robot.call("2dDetection", &json!({"object": "giraffe"})).unwrap();
    assert_eq!(empty.status, Status::Failed);
    assert_eq!(empty.feedback.as_deref(), Some("Detection result is empty."));
}

/// Call `pick` with `args`; it must be refused as invalid with a violation at `pointer`
/// whose reason contains `reason`, and the arm must not have moved.
fn assert_refused(args: serde_json::Value, pointer: &str, reason: &str) {
    let (robot, probe) = tabletop();
    let outcome = robot.call("pick", &args).unwrap();
    assert_eq!(outcome.status, Status::Failed);
    assert_eq!(outcome.cause, Some(Cause::InvalidArgs), "{outcome:?}");
    assert!(
        outcome.violations.iter().any(|v| v.pointer == pointer && v.reason.contains(reason)),
        "expected a violation at {pointer:?} containing {reason:?}, got {:?}",
        outcome.violations
    );
    let feedback = outcome.feedback.unwrap();
    assert!(feedback.contains("Nothing was executed"), "{feedback}");
    assert!(!arm_moved(&probe.commands()), "the arm moved: {:?}", probe.commands());
    assert!(probe.commands().is_empty(), "a capability was touched: {:?}", probe.commands());
}

#[test]
fn a_box_of_three_numbers_is_refused() {
    assert_refused(json!({"object": "red block", "box": [200, 200, 240]}), "/box", "less than 4 items");
}

#[test]
fn a_box_of_five_numbers_is_refused() {
    assert_refused(json!({"object": "red block", "box": [1, 2, 3, 4, 5]}), "/box", "");
}

#[test]
fn a_string_box_is_refused() {
    assert_refused(json!({"object": "red block", "box": "[200, 200, 240, 240]"}), "/box", "not of type \"array\"");
}

#[test]
fn an_unknown_field_is_refused() {
    assert_refused(
        json!({"object": "red block", "box": [200, 200, 240, 240], "force": 3}),
        "",
        "'force' was unexpected",
    );
}

#[test]
fn a_missing_field_is_refused() {
    assert_refused(json!({"object": "red block"}), "", "\"box\" is a required property");
}

#[test]
fn a_wrong_type_is_refused() {
    assert_refused(json!({"object": 7, "box": [200, 200, 240, 240]}), "/object", "not of type \"string\"");
}

#[test]
fn a_box_outside_the_image_is_refused() {
    assert_refused(json!({"object": "red block", "box": [200, 200, 700, 240]}), "/box/2", "maximum of 640");
    assert_refused(json!({"object": "red block", "box": [-1, 200, 240, 240]}), "/box/0", "minimum of 0");
}

#[test]
fn every_violation_is_listed() {
    let (robot, _) = tabletop();
    let outcome = robot.call("put", &json!({"object1": 3, "box": [0, 0, 999, 0], "extra": true})).unwrap();
    assert_eq!(outcome.cause, Some(Cause::InvalidArgs));
    assert!(outcome.violations.len() >= 4, "{:?}", outcome.violations);
}

#[test]
fn an_unknown_skill_is_an_error_not_an_outcome() {
    let (robot, probe) = tabletop();
    let err = robot.call("teleport", &json!({})).unwrap_err();
    assert!(err.to_string().contains("no skill named 'teleport'"), "{err}");
    assert!(probe.commands().is_empty());
}

#[test]
fn the_tools_are_the_eight_tabletop_functions() {
    let (robot, _) = tabletop();
    let names: Vec<String> =
        robot.tools().iter().map(|t| t["function"]["name"].as_str().unwrap().to_string()).collect();
    assert_eq!(names, ["2dDetection", "pick", "put", "open", "close", "pushButton", "wipe", "taskFinish"]);
    for tool in robot.tools() {
        assert_eq!(tool["type"], "function");
        assert_eq!(tool["function"]["parameters"]["type"], "object");
    }
}
