//! The mobile base: sites, driving, moving along a table, following people, faces.

mod common;

use common::world;
use lightplanner_sim::{Category, EventKind, Pose, Scene, World};

fn apartment() -> World {
    world("apartment", 0)
}

fn centre_point(w: &World, bbox: [f64; 4]) -> [f64; 3] {
    w.pixel_to_point((bbox[0] + bbox[2]) / 2.0, (bbox[1] + bbox[3]) / 2.0).unwrap()
}

#[test]
fn only_the_current_sites_table_is_seen() {
    let mut w = apartment();
    assert_eq!(w.current_site().as_deref(), Some("hallway"));
    assert!(w.detect_ground_truth("cup").is_empty(), "the cups are in the kitchen");
    assert_eq!(w.detect_ground_truth("green block").len(), 1);
    w.navigate("kitchen").unwrap();
    assert_eq!(w.current_site().as_deref(), Some("kitchen"));
    let labels: Vec<String> = w.detect_ground_truth("cup").into_iter().map(|d| d.label).collect();
    assert_eq!(labels.len(), 2, "{labels:?}");
    assert!(w.detect_ground_truth("green block").is_empty(), "the hall table is 4.5 m away");
    let state = w.state();
    assert_eq!(state.base_site.as_deref(), Some("kitchen"));
    assert!(state.at_site("red_cup", "kitchen") && state.at_site("green_block", "hallway"));
    assert!(matches!(&state.events.last().unwrap().kind, EventKind::Navigated { to, .. } if to == "kitchen"));
}

#[test]
fn the_base_drives_only_with_the_arm_at_home_and_to_known_sites() {
    let mut w = apartment();
    let err = w.navigate("garage").unwrap_err().to_string();
    assert!(err.contains("the sites are: hallway, kitchen, living-room, study"), "{err}");
    w.move_linear(Pose { x: 0.25, y: 0.0, z: 0.30, ..lightplanner_sim::HOME }, 0.1).unwrap();
    let err = w.navigate("kitchen").unwrap_err().to_string();
    assert!(err.contains("not at home"), "{err}");
    assert_eq!(w.current_site().as_deref(), Some("hallway"), "a refused drive leaves the base where it was");
    w.home().unwrap();
    w.navigate("kitchen").unwrap();
}

#[test]
fn a_held_object_travels_with_the_base() {
    let mut w = apartment();
    let d = w.detect_ground_truth("green block").remove(0);
    let p = centre_point(&w, d.bbox);
    w.gripper_open().unwrap();
    w.move_linear(Pose { x: p[0], y: p[1], z: p[2] + 0.1, ..lightplanner_sim::HOME }, 0.1).unwrap();
    w.move_linear(Pose { x: p[0], y: p[1], z: p[2] - 0.015, ..lightplanner_sim::HOME }, 0.1).unwrap();
    assert!(w.gripper_close().unwrap().holding);
    w.move_linear(Pose { x: p[0], y: p[1], z: p[2] + 0.1, ..lightplanner_sim::HOME }, 0.1).unwrap();
    w.home().unwrap();
    w.navigate("study").unwrap();
    let state = w.state();
    assert_eq!(state.holding(), Some("green_block"));
    assert!(state.at_site("green_block", "study"), "held, it is where the base is");
    assert!(state.at_site("key_bowl", "hallway"));
}

#[test]
fn approach_brings_the_target_to_the_arm_within_the_tables_length() {
    let mut w = apartment();
    w.navigate("kitchen").unwrap();
    let cup = w.detect_ground_truth("red cup").remove(0);
    let p = centre_point(&w, cup.bbox);
    assert!(p[1] > 0.12, "the red cup starts off to the side: {p:?}");
    w.approach(p).unwrap();
    let cup = w.state().object("red_cup").unwrap().position;
    // The box is clipped at the image edge, so its centre is not quite the cup's centre.
    assert!((cup[0] - 0.30).abs() < 0.025 && cup[1].abs() < 0.025, "now in front of the arm: {cup:?}");
    assert_eq!(w.current_site().as_deref(), Some("kitchen"));
    let err = w.approach([0.30, 2.0, 0.0]).unwrap_err().to_string();
    assert!(err.contains("along the table"), "{err}");
    let err = w.approach([f64::NAN, 0.0, 0.0]).unwrap_err().to_string();
    assert!(err.contains("not finite"), "{err}");
}

#[test]
fn following_a_person_takes_the_base_and_what_they_hold_to_their_site() {
    let mut w = apartment();
    let faces = w.faces();
    assert_eq!(faces.len(), 1);
    assert_eq!(faces[0].id, "bob");
    let block = w.detect_ground_truth("green block").remove(0);
    let err = w.follow(centre_point(&w, block.bbox)).unwrap_err().to_string();
    assert!(err.contains("no person"), "{err}");
    let bob = centre_point(&w, faces[0].bbox);
    assert_eq!(w.follow(bob).unwrap(), "study");
    let state = w.state();
    assert_eq!(state.base_site.as_deref(), Some("study"));
    assert!(state.at_site("bob", "study"));
    assert_eq!(w.faces().first().map(|f| f.id.as_str()), Some("bob"), "Bob is in view again at the study");
    let bob = centre_point(&w, w.faces()[0].bbox);
    let err = w.follow(bob).unwrap_err().to_string();
    assert!(err.contains("staying here"), "{err}");
    let person = state.object("bob").unwrap();
    assert_eq!(person.category, Category::Person);
    assert_eq!(person.face_id.as_deref(), Some("bob"));
}

#[test]
fn a_person_is_not_graspable_and_fixed_arms_have_no_base() {
    let mut w = world("blocks-basic", 0);
    assert!(!w.is_mobile());
    let err = w.navigate("kitchen").unwrap_err().to_string();
    assert!(err.contains("no sites"), "{err}");
    assert!(w.faces().is_empty());
    assert!(!Category::Person.graspable());
}

#[test]
fn scene_rules_for_sites_and_people_name_the_field() {
    let parse = |sites: &str, objects: &str| {
        Scene::from_json_str(&format!(r#"{{"name":"m","sites":[{sites}],"objects":[{objects}]}}"#))
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };
    let a = r#"{"name":"a","room":"r","x":0,"y":0}"#;
    let near = r#"{"name":"b","room":"r","x":1,"y":1}"#;
    let block = r#"{"id":"b","name":"b","category":"block","color":"red","size":[0.04,0.04,0.04],"x":0.2,"y":0}"#;
    assert!(parse(&format!("{a},{near}"), block).contains("at least 3 m apart"));
    let faceless =
        r#"{"id":"p","name":"person","category":"person","color":"pink","size":[0.08,0.16,0.1],"x":0.3,"y":0}"#;
    assert!(parse(a, faceless).contains("needs a `face_id`"));
    let lost = r#"{"id":"b","name":"b","category":"block","color":"red","size":[0.04,0.04,0.04],"x":0.2,"y":0,"site":"attic"}"#;
    assert!(parse(a, lost).contains("`site` names 'attic'"));
    let walking_block = r#"{"id":"b","name":"b","category":"block","color":"red","size":[0.04,0.04,0.04],"x":0.2,"y":0,"walks_to":"a"}"#;
    assert!(parse(a, walking_block).contains("`walks_to` applies only to category 'person'"));
}
