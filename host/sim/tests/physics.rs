//! Physical rules, exercised through the skills' motion protocols.

mod common;

use common::*;
use lightplanner_sim::protocols::{close_drawer, open_drawer, pick, push_button, put, wipe};
use lightplanner_sim::{HOME, Pose, SimError};

#[test]
fn pick_with_the_right_box_grasps_that_block() {
    let mut w = world("blocks-basic", 0);
    let b = bbox(&mut w, "block", "red block");
    let g = pick(&mut w, b).unwrap();
    assert!(g.closed && g.holding);
    let s = w.state();
    assert_eq!(s.holding(), Some("red_block"));
    let red = s.object("red_block").unwrap();
    assert!(red.held && red.position[2] > 0.25, "lifted with the tool to home: {red:?}");
    assert_eq!(w.pose(), HOME);
    assert_eq!(s.count_events("picked"), 1);
    assert_eq!(w.evaluate("pick(red block)"), None);
}

#[test]
fn pick_with_the_neighbours_box_grasps_the_neighbour() {
    let mut w = world("blocks-basic", 0);
    let blue = bbox(&mut w, "block", "blue block");
    pick(&mut w, blue).unwrap();
    assert_eq!(w.state().holding(), Some("blue_block"));
    let fb = w.evaluate("pick(red block)").unwrap();
    assert!(fb.contains("holding 'blue block', not 'red block'"), "{fb}");
}

#[test]
fn a_box_ten_cm_off_grasps_nothing() {
    let mut w = custom(&block("red_block", 0.04, 0.22, 0.05));
    let b = bbox(&mut w, "red block", "red block");
    // 10 cm at ~0.4 m depth is ~154 px; shift to the right (robot's -y), onto empty table.
    let off = shifted(b, 154.0, 0.0);
    let g = pick(&mut w, off).unwrap();
    assert!(g.closed && !g.holding);
    let s = w.state();
    assert_eq!(s.holding(), None);
    assert!(s.is_on("red_block", "table"));
    assert_eq!(s.count_events("grasp_missed"), 1);
    let fb = w.evaluate("pick(red block)").unwrap();
    assert!(fb.contains("closed on nothing") && fb.contains("'red block'"), "{fb}");
}

#[test]
fn a_box_a_little_off_still_grasps() {
    let mut w = custom(&block("red_block", 0.04, 0.22, 0.05));
    let b = bbox(&mut w, "red block", "red block");
    pick(&mut w, shifted(b, 25.0, 0.0)).unwrap();
    assert_eq!(w.state().holding(), Some("red_block"));
}

#[test]
fn unreachable_below_table_and_too_fast_are_refused() {
    let mut w = world("blocks-basic", 0);
    let e = w.move_linear(Pose::down(0.61, 0.0, 0.10), 0.1).unwrap_err();
    assert!(matches!(e, SimError::Unreachable(_)));
    assert!(e.to_string().contains("target (0.61, 0.00, 0.10) is outside the arm's reach (0.50 m)"), "{e}");
    assert!(matches!(w.move_linear(Pose::down(0.2, 0.0, -0.02), 0.1), Err(SimError::BelowTable(_))));
    assert!(matches!(w.move_linear(Pose::down(0.2, 0.0, 0.2), 0.5), Err(SimError::TooFast(_))));
    assert!(matches!(w.move_linear(Pose::down(0.2, f64::NAN, 0.2), 0.1), Err(SimError::NotFinite(_))));
    assert_eq!(w.pose(), HOME, "refused moves do not move the arm");
    assert!(w.evaluate("move").unwrap().contains("refused"));
}

#[test]
fn put_onto_a_block_stacks() {
    let mut w = world("blocks-basic", 0);
    let green = bbox(&mut w, "block", "green block");
    pick(&mut w, green).unwrap();
    let yellow = bbox(&mut w, "block", "yellow block");
    put(&mut w, yellow).unwrap();
    let s = w.state();
    assert!(s.is_on("green_block", "yellow_block"), "{:?}", s.object("green_block"));
    assert!(s.is_above("green_block", "table") || s.is_on("yellow_block", "table"));
    assert!((s.object("green_block").unwrap().position[2] - 0.06).abs() < 1e-6);
    assert!(!s.toppled("green_block"));
    assert_eq!(w.evaluate("put green block on yellow block"), None);
    // The stacked block still shows and can be picked again from its own box.
    let g2 = bbox(&mut w, "green block", "green block");
    pick(&mut w, g2).unwrap();
    assert_eq!(w.state().holding(), Some("green_block"));
}

#[test]
fn put_into_bowl_and_box_contains() {
    let mut w = world("blocks-basic", 0);
    let red = bbox(&mut w, "block", "red block");
    pick(&mut w, red).unwrap();
    let bowl = bbox(&mut w, "bowl", "bowl");
    put(&mut w, bowl).unwrap();
    let blue = bbox(&mut w, "block", "blue block");
    pick(&mut w, blue).unwrap();
    let bx = bbox(&mut w, "box", "box");
    put(&mut w, bx).unwrap();
    let s = w.state();
    assert!(s.is_in("red_block", "bowl") && !s.is_on("red_block", "bowl"), "{:?}", s.object("red_block"));
    assert!(s.is_in("blue_block", "box"), "{:?}", s.object("blue_block"));
    assert!((s.object("red_block").unwrap().position[2] - 0.005).abs() < 1e-6, "rests on the bowl's floor");
    assert_eq!(w.evaluate("put red block in bowl"), None);
    // Still visible inside the open containers.
    assert_eq!(w.detect("red block").len(), 1);
}

#[test]
fn put_onto_plate_rests_on_it() {
    let mut w = world("blocks-basic", 0);
    let b = bbox(&mut w, "block", "blue block");
    pick(&mut w, b).unwrap();
    let plate = bbox(&mut w, "plate", "plate");
    put(&mut w, plate).unwrap();
    assert!(w.state().is_on("blue_block", "plate"));
}

#[test]
fn a_large_block_topples_off_a_much_smaller_one() {
    let mut w = world("blocks-basic", 0);
    let yellow = bbox(&mut w, "block", "yellow block");
    pick(&mut w, yellow).unwrap();
    let green = bbox(&mut w, "block", "green block");
    put(&mut w, green).unwrap();
    let s = w.state();
    assert!(s.toppled("yellow_block"));
    assert!(s.is_on("yellow_block", "table"), "{:?}", s.object("yellow_block"));
    assert_eq!(s.count_events("toppled"), 1);
    let fb = w.evaluate("put yellow block on green block").unwrap();
    assert!(fb.contains("toppled"), "{fb}");
}

#[test]
fn releasing_high_drops() {
    let mut w = world("blocks-basic", 0);
    let b = bbox(&mut w, "block", "blue block");
    pick(&mut w, b).unwrap();
    w.gripper_open().unwrap();
    let s = w.state();
    assert_eq!(s.count_events("dropped"), 1);
    assert!(s.is_on("blue_block", "table"));
}

#[test]
fn carrying_a_stack_moves_what_rests_on_it() {
    let mut w = world("stacking-tower", 0);
    // Grasp the purple block low on its side, under the white one on top.
    let s0 = w.state();
    let purple = s0.object("purple_block").unwrap().position;
    w.move_linear(Pose::down(purple[0] - 0.02, purple[1], 0.15), 0.2).unwrap();
    w.move_linear(Pose::down(purple[0] - 0.02, purple[1], 0.03), 0.2).unwrap();
    assert!(w.gripper_close().unwrap().holding);
    w.move_linear(Pose::down(purple[0] - 0.02, purple[1], 0.20), 0.2).unwrap();
    let s = w.state();
    assert_eq!(s.holding(), Some("purple_block"));
    assert!(s.object("white_block").unwrap().held);
    assert!(s.is_on("white_block", "purple_block") || s.object("white_block").unwrap().held);
    assert!(s.object("white_block").unwrap().position[2] > 0.2);
}

#[test]
fn a_closed_drawer_is_a_surface_not_a_container() {
    let mut w = world("kitchen-drawer", 0);
    let g = bbox(&mut w, "block", "green block");
    pick(&mut w, g).unwrap();
    let d = bbox(&mut w, "drawer", "drawer");
    put(&mut w, d).unwrap();
    let s = w.state();
    assert!(s.is_on("green_block", "drawer") && !s.is_in("green_block", "drawer"), "{:?}", s.object("green_block"));
    let fb = w.evaluate("put green block in drawer").unwrap();
    assert!(fb.contains("not inside 'drawer'") && fb.contains("closed"), "{fb}");
}

#[test]
fn open_put_inside_and_close_the_drawer() {
    let mut w = world("kitchen-drawer", 0);
    let handle = bbox(&mut w, "drawer", "drawer handle");
    open_drawer(&mut w, handle).unwrap();
    let s = w.state();
    assert!(s.drawer_open("drawer"), "{:?}", s.object("drawer"));
    assert_eq!(s.count_events("drawer_opened"), 1);
    assert_eq!(w.evaluate("open the drawer"), None);
    assert!(!w.gripper().holding);

    let g = bbox(&mut w, "block", "green block");
    pick(&mut w, g).unwrap();
    let tray = bbox(&mut w, "drawer", "drawer");
    put(&mut w, tray).unwrap();
    let s = w.state();
    assert!(s.is_in("green_block", "drawer"), "{:?}", s.object("green_block"));
    assert_eq!(w.detect("green block").len(), 1, "visible in the open tray");
    let before = s.object("green_block").unwrap().position;

    let handle = bbox(&mut w, "handle", "drawer handle");
    close_drawer(&mut w, handle).unwrap();
    let s = w.state();
    assert!(s.drawer_closed("drawer") && !s.drawer_open("drawer"));
    assert!(s.is_in("green_block", "drawer"));
    let after = s.object("green_block").unwrap().position;
    assert!(after[0] - before[0] > 0.05, "contents slide in with the tray: {before:?} -> {after:?}");
    assert!(w.detect("green block").is_empty(), "hidden in the closed drawer");
    assert_eq!(s.count_events("drawer_closed"), 1);
}

#[test]
fn opening_with_the_cabinet_box_does_not_open() {
    let mut w = world("kitchen-drawer", 0);
    let body = bbox(&mut w, "drawer", "drawer");
    // The fingers meet the cabinet top, close on nothing, and the pull drags the tool into the
    // cabinet top: an honest collision.
    let e = open_drawer(&mut w, body).unwrap_err();
    assert!(matches!(e, SimError::Collision(_)), "{e}");
    assert!(!w.state().drawer_open("drawer"));
    let fb = w.evaluate("open(drawer)").unwrap();
    assert!(fb.contains("never held its handle"), "{fb}");
}

#[test]
fn a_drawer_pulled_sideways_slips() {
    let mut w = world("kitchen-drawer", 0);
    let h = bbox(&mut w, "handle", "drawer handle");
    let p = w.pixel_to_point((h[0] + h[2]) / 2.0, (h[1] + h[3]) / 2.0).unwrap();
    w.move_linear(Pose::down(p[0], p[1], p[2] + 0.1), 0.2).unwrap();
    w.move_linear(Pose::down(p[0], p[1], p[2] - 0.01), 0.2).unwrap();
    assert!(w.gripper_close().unwrap().holding);
    w.move_linear(Pose::down(p[0], p[1] + 0.10, p[2] - 0.01), 0.2).unwrap();
    let s = w.state();
    assert!(!w.gripper().holding && !s.drawer_open("drawer"));
    assert_eq!(s.count_events("handle_slipped"), 1);
}

#[test]
fn hidden_block_appears_when_the_drawer_opens() {
    let mut w = world("drawer-stash", 0);
    assert!(w.detect("yellow block").is_empty());
    let h = bbox(&mut w, "drawer", "drawer handle");
    open_drawer(&mut w, h).unwrap();
    let y = bbox(&mut w, "block", "yellow block");
    pick(&mut w, y).unwrap();
    assert_eq!(w.state().holding(), Some("yellow_block"));
    let bowl = bbox(&mut w, "bowl", "bowl");
    put(&mut w, bowl).unwrap();
    assert!(w.state().is_in("yellow_block", "bowl"));
}

#[test]
fn button_toggles_on_each_press() {
    let mut w = world("kitchen-drawer", 0);
    let b = bbox(&mut w, "button", "red button");
    push_button(&mut w, b).unwrap();
    assert!(w.state().button_pressed("button"));
    push_button(&mut w, b).unwrap();
    let s = w.state();
    assert!(!s.button_pressed("button"));
    assert_eq!(s.count_events("button_toggled"), 2);
}

#[test]
fn a_shallow_press_does_not_toggle() {
    let mut w = world("kitchen-drawer", 0);
    let b = bbox(&mut w, "button", "red button");
    let p = w.pixel_to_point((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0).unwrap();
    w.gripper_close().unwrap();
    w.move_linear(Pose::down(p[0], p[1], p[2] + 0.05), 0.2).unwrap();
    w.move_linear(Pose::down(p[0], p[1], p[2] - 0.001), 0.2).unwrap();
    assert!(!w.state().button_pressed("button"));
    assert!(w.evaluate("pushButton(red button)").unwrap().contains("only 1.0 mm"));
}

#[test]
fn wiping_the_stain_cleans_it_and_half_a_wipe_does_not() {
    let mut w = world("kitchen-drawer", 0);
    let b = bbox(&mut w, "dirty area", "coffee stain");
    let half = [b[0], b[1], b[2], (b[1] + b[3]) / 2.0];
    wipe(&mut w, half).unwrap();
    let s = w.state();
    assert!(!s.stain_clean("stain"));
    let fb = w.evaluate("wipe(coffee stain)").unwrap();
    assert!(fb.contains("% wiped"), "{fb}");
    wipe(&mut w, b).unwrap();
    let s = w.state();
    assert!(s.stain_clean("stain"), "{:?}", s.object("stain"));
    assert_eq!(s.count_events("stain_cleaned"), 1);
}

#[test]
fn a_sideways_move_into_a_bowl_collides() {
    // (A free-standing block would be pushed instead: tests/push.rs.)
    let mut w = world("blocks-basic", 0);
    w.gripper_close().unwrap();
    w.move_linear(Pose::down(0.28, -0.04, 0.02), 0.2).unwrap();
    let e = w.move_linear(Pose::down(0.28, -0.20, 0.02), 0.2).unwrap_err();
    assert!(matches!(e, SimError::Collision(_)), "{e}");
    assert!(e.to_string().contains("bowl"), "{e}");
    let p = w.pose();
    assert!(p.y < -0.06 && p.y > -0.08, "stopped at the bowl's wall: {p:?}");
    assert_eq!(w.state().count_events("collision"), 1);
    assert_eq!(w.state().count_events("pushed"), 0);
}

#[test]
fn descending_onto_a_cabinet_stops_on_contact() {
    let mut w = world("kitchen-drawer", 0);
    let body = bbox(&mut w, "drawer", "drawer");
    let g = pick(&mut w, body).unwrap();
    assert!(!g.holding);
    assert_eq!(w.state().count_events("collision"), 0, "a guarded descent is not a collision");
}

#[test]
fn a_tall_block_put_into_a_bowl_lands_on_the_floor() {
    let mut w = world("blocks-basic", 0);
    let y = bbox(&mut w, "block", "yellow block");
    pick(&mut w, y).unwrap();
    let bx = bbox(&mut w, "box", "box");
    put(&mut w, bx).unwrap();
    let s = w.state();
    assert!(s.is_in("yellow_block", "box"), "{:?}", s.object("yellow_block"));
    assert_eq!(s.count_events("dropped"), 0);
}
