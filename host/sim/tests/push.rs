//! Pushing a block with the closed gripper: it slides, or the world refuses with the reason.

mod common;

use common::*;
use lightplanner_sim::{Pose, SimError, World};

/// Close the gripper high above the table, lower it at (x, y) to 2 cm and move it by
/// (dx, dy) at that height.
fn push(w: &mut World, x: f64, y: f64, dx: f64, dy: f64) -> Result<(), SimError> {
    w.move_linear(Pose::down(x, y, 0.20), 0.2)?;
    w.gripper_close()?;
    w.move_linear(Pose::down(x, y, 0.02), 0.2)?;
    w.move_linear(Pose::down(x + dx, y + dy, 0.02), 0.05)
}

#[test]
fn a_block_slides_by_the_rest_of_the_move() {
    let mut w = custom(&block("red_block", 0.04, 0.30, 0.0));
    // Start 5 cm behind the block's centre (3 cm behind its face), push 13 cm along +x: the
    // block moves 10 cm.
    push(&mut w, 0.25, 0.0, 0.13, 0.0).unwrap();
    let s = w.state();
    let red = s.object("red_block").unwrap();
    assert!((red.position[0] - 0.40).abs() < 0.003, "{red:?}");
    assert!(red.position[1].abs() < 1e-9);
    assert!(s.is_on("red_block", "table"));
    assert_eq!(s.count_events("pushed"), 1);
    assert_eq!(s.count_events("collision"), 0);
    assert_eq!(s.count_events("grasp_missed"), 0, "closing high above the table is not a missed grasp");
}

#[test]
fn a_push_over_the_table_edge_is_refused() {
    let mut w = custom(&block("red_block", 0.04, 0.20, 0.20));
    let err = push(&mut w, 0.20, 0.15, 0.0, 0.15).unwrap_err();
    assert!(matches!(&err, SimError::Collision(m) if m.contains("table's edge")), "{err}");
    let s = w.state();
    let red = s.object("red_block").unwrap();
    assert!((red.position[1] - 0.20).abs() < 1e-9, "unmoved: {red:?}");
    assert_eq!(s.count_events("pushed"), 0);
    assert!(w.pose().y < 0.181, "the arm stopped at the block's face: {:?}", w.pose());
}

#[test]
fn a_push_into_another_object_is_refused() {
    let objects = [block("red_block", 0.04, 0.25, 0.0), block("blue_block", 0.04, 0.34, 0.0)].join(",");
    let mut w = custom(&objects);
    let err = push(&mut w, 0.20, 0.0, 0.12, 0.0).unwrap_err();
    assert!(matches!(&err, SimError::Collision(m) if m.contains("into 'blue block'")), "{err}");
    let s = w.state();
    assert!((s.object("red_block").unwrap().position[0] - 0.25).abs() < 1e-9);
    assert!((s.object("blue_block").unwrap().position[0] - 0.34).abs() < 1e-9);
}

#[test]
fn open_fingers_straddle_instead_of_pushing() {
    let mut w = custom(&block("red_block", 0.04, 0.30, 0.0));
    w.move_linear(Pose::down(0.25, 0.0, 0.02), 0.2).unwrap();
    w.move_linear(Pose::down(0.38, 0.0, 0.02), 0.05).unwrap();
    assert!((w.state().object("red_block").unwrap().position[0] - 0.30).abs() < 1e-9);
    assert_eq!(w.state().count_events("pushed"), 0);
}

#[test]
fn a_stack_is_not_pushed() {
    let objects = [block("red_block", 0.04, 0.30, 0.0), block("blue_block", 0.03, 0.30, 0.0)].join(",");
    let mut w = custom(&objects);
    let err = push(&mut w, 0.25, 0.0, 0.10, 0.0).unwrap_err();
    assert!(matches!(&err, SimError::Collision(m) if m.contains("rests on 'red block'")), "{err}");
}
