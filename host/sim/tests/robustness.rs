//! The correct plan succeeds under placement jitter: with noise-free boxes, the skills'
//! protocols achieve their effects for many seeds (so benchmark failures are the planner's).

mod common;

use common::*;
use lightplanner_sim::World;
use lightplanner_sim::protocols::{close_drawer, open_drawer, pick, push_button, put, wipe};

fn gt(w: &World, query: &str, label: &str) -> [f64; 4] {
    w.detect_ground_truth(query)
        .into_iter()
        .find(|d| d.label == label)
        .unwrap_or_else(|| panic!("no ground-truth '{label}' for '{query}'"))
        .bbox
}

#[test]
fn blocks_basic_plans_succeed_for_many_seeds() {
    for seed in 0..25 {
        let mut w = world("blocks-basic", seed);
        let b = gt(&w, "block", "red block");
        pick(&mut w, b).unwrap();
        let b = gt(&w, "bowl", "bowl");
        put(&mut w, b).unwrap();
        let b = gt(&w, "block", "yellow block");
        pick(&mut w, b).unwrap();
        let b = gt(&w, "box", "box");
        put(&mut w, b).unwrap();
        let b = gt(&w, "block", "green block");
        pick(&mut w, b).unwrap();
        let b = gt(&w, "block", "blue block");
        put(&mut w, b).unwrap();
        let s = w.state();
        assert!(s.is_in("red_block", "bowl"), "seed {seed}: {:?}", s.object("red_block"));
        assert!(s.is_in("yellow_block", "box"), "seed {seed}: {:?}", s.object("yellow_block"));
        assert!(s.is_on("green_block", "blue_block"), "seed {seed}: {:?}", s.object("green_block"));
    }
}

#[test]
fn kitchen_drawer_plans_succeed_for_many_seeds() {
    for seed in 0..25 {
        let mut w = world("kitchen-drawer", seed);
        let b = gt(&w, "drawer", "drawer handle");
        open_drawer(&mut w, b).unwrap();
        let b = gt(&w, "block", "green block");
        pick(&mut w, b).unwrap();
        let b = gt(&w, "drawer", "drawer");
        put(&mut w, b).unwrap();
        let b = gt(&w, "drawer", "drawer handle");
        close_drawer(&mut w, b).unwrap();
        let b = gt(&w, "button", "red button");
        push_button(&mut w, b).unwrap();
        let b = gt(&w, "stain", "coffee stain");
        wipe(&mut w, b).unwrap();
        let s = w.state();
        assert!(
            s.is_in("green_block", "drawer") && s.drawer_closed("drawer"),
            "seed {seed}: {:?}",
            s.object("green_block")
        );
        assert!(s.button_pressed("button") && s.stain_clean("stain"), "seed {seed}");
    }
}

#[test]
fn drawer_stash_and_tower_plans_succeed_for_many_seeds() {
    for seed in 0..25 {
        let mut w = world("drawer-stash", seed);
        let b = gt(&w, "drawer", "drawer handle");
        open_drawer(&mut w, b).unwrap();
        let b = gt(&w, "block", "yellow block");
        pick(&mut w, b).unwrap();
        let b = gt(&w, "bowl", "bowl");
        put(&mut w, b).unwrap();
        let b = gt(&w, "button", "green button");
        push_button(&mut w, b).unwrap();
        let s = w.state();
        assert!(s.is_in("yellow_block", "bowl") && !s.button_pressed("button"), "seed {seed}");

        let mut t = world("stacking-tower", seed);
        let b = gt(&t, "block", "white block");
        pick(&mut t, b).unwrap();
        let b = gt(&t, "plate", "plate");
        put(&mut t, b).unwrap();
        let b = gt(&t, "block", "orange block");
        pick(&mut t, b).unwrap();
        let b = gt(&t, "block", "purple block");
        put(&mut t, b).unwrap();
        let b = gt(&t, "block", "pink block");
        pick(&mut t, b).unwrap();
        let b = gt(&t, "block", "orange block");
        put(&mut t, b).unwrap();
        let s = t.state();
        assert!(s.is_on("white_block", "plate"), "seed {seed}");
        assert!(s.is_on("orange_block", "purple_block") && s.is_on("pink_block", "orange_block"), "seed {seed}");
        assert!(s.is_above("pink_block", "purple_block"));
    }
}
