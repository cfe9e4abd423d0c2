//! The world the planners need: several objects of the same name told apart by their boxes,
//! and a put onto a surface that already holds something landing beside it.

use lightplanner::capability::sim::SimBackend;
use lightplanner::oracle::object_at;
use lightplanner::robot::{Backing, Robot};
use serde_json::{Value, json};

/// Two red blocks, a plate with a green block on its centre, and a blue block.
const SCENE: &str = r#"{
  "name": "look-alikes",
  "objects": [
    { "id": "red_near", "name": "red block", "category": "block", "color": "red", "size": [0.04, 0.04, 0.04], "x": 0.30, "y": 0.10 },
    { "id": "red_far", "name": "red block", "category": "block", "color": "red", "size": [0.04, 0.04, 0.04], "x": 0.32, "y": -0.08 },
    { "id": "blue_block", "name": "blue block", "category": "block", "color": "blue", "size": [0.04, 0.04, 0.04], "x": 0.20, "y": -0.10 },
    { "id": "plate", "name": "plate", "category": "plate", "color": "white", "radius": 0.08, "height": 0.015, "x": 0.15, "y": 0.10 },
    { "id": "green_block", "name": "green block", "category": "block", "color": "green", "size": [0.03, 0.03, 0.03], "x": 0.15, "y": 0.10, "z": 0.015 }
  ]
}"#;

fn look_alikes(dir: &tempfile::TempDir) -> Robot {
    let path = dir.path().join("look-alikes.json");
    std::fs::write(&path, SCENE).unwrap();
    let scene = path.display().to_string();
    Robot::open("ur3-tabletop", Backing::Profile { scene: Some(&scene), seed: 0 }).unwrap()
}

fn detect(robot: &Robot, query: &str) -> Vec<Value> {
    let outcome = robot.call("2dDetection", &json!({ "object": query })).unwrap();
    assert!(outcome.is_success(), "{outcome:?}");
    outcome.result.unwrap().as_array().unwrap().clone()
}

/// The scene id under the centre of `bbox`.
fn owner(robot: &Robot, bbox: &Value) -> String {
    let b: Vec<f64> = bbox.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let b = [b[0], b[1], b[2], b[3]];
    robot
        .with_backend(move |be| be.as_any_mut().downcast_mut::<SimBackend>().and_then(|s| object_at(&s.world, b)))
        .unwrap()
        .expect("the box shows an object")
}

#[test]
fn two_objects_of_the_same_name_are_picked_by_their_boxes() {
    let dir = tempfile::tempdir().unwrap();
    let mut picked = Vec::new();
    for index in 0..2 {
        let robot = look_alikes(&dir);
        let found = detect(&robot, "red block");
        assert_eq!(found.len(), 2, "{found:?}");
        let bbox = found[index]["box"].clone();
        let want = owner(&robot, &bbox);
        let outcome = robot.call("pick", &json!({ "object": "red block", "box": bbox })).unwrap();
        assert!(outcome.is_success(), "picking {want}: {outcome:?}");
        let state = robot.world_state().unwrap();
        assert_eq!(state.holding(), Some(want.as_str()));
        picked.push(want);
    }
    picked.sort();
    assert_eq!(picked, ["red_far", "red_near"], "each box picked its own block");
}

#[test]
fn a_put_on_a_plate_that_holds_a_block_lands_beside_the_block() {
    let dir = tempfile::tempdir().unwrap();
    let robot = look_alikes(&dir);
    let blue = detect(&robot, "blue block")[0]["box"].clone();
    assert!(robot.call("pick", &json!({ "object": "blue block", "box": blue })).unwrap().is_success());
    let plate = detect(&robot, "plate")[0]["box"].clone();
    let outcome = robot.call("put", &json!({ "object1": "blue block", "object2": "plate", "box": plate })).unwrap();
    assert!(outcome.is_success(), "{outcome:?}");
    let state = robot.world_state().unwrap();
    let placed = state.object("blue_block").unwrap();
    assert_eq!(placed.rests_on.as_deref(), Some("plate"), "{placed:?}");
    assert!(!placed.toppled);
    let green = state.object("green_block").unwrap();
    assert_eq!(green.rests_on.as_deref(), Some("plate"), "the green block stays where it was: {green:?}");
}

#[test]
fn a_put_on_either_of_two_blocks_of_the_same_name_stacks_on_the_one_whose_box_it_was_given() {
    let dir = tempfile::tempdir().unwrap();
    for index in 0..2 {
        let robot = look_alikes(&dir);
        let blue = detect(&robot, "blue block")[0]["box"].clone();
        assert!(robot.call("pick", &json!({ "object": "blue block", "box": blue })).unwrap().is_success());
        let red = detect(&robot, "red block")[index]["box"].clone();
        let want = owner(&robot, &red);
        let outcome =
            robot.call("put", &json!({ "object1": "blue block", "object2": "red block", "box": red })).unwrap();
        assert!(outcome.is_success(), "stacking on {want}: {outcome:?}");
        let on = robot.world_state().unwrap().object("blue_block").unwrap().rests_on.clone();
        assert_eq!(on.as_deref(), Some(want.as_str()), "stacking keeps the block's centre");
    }
}
