//! The stack rule memory states ("Stacked: the white block's box lies over the purple
//! block's") against the simulator's truth: on every shipped scene and on generated ones, at
//! several seeds, the pairs the detected boxes give are exactly the detected blocks resting on
//! one another, the top one named first.

use super::shipped;
use lightplanner::stacked;
use lightplanner_sim::World;
use std::collections::BTreeSet;

/// Stacks as (top, below) labels.
type Stacks = BTreeSet<(String, String)>;

/// The stacks `stacked::pairs` finds among the blocks a noise-free detection returns, and the
/// ones the world holds among them, as (top, below) labels.
fn found_and_true(world: &World) -> (Stacks, Stacks) {
    let detections = world.detect_ground_truth("block");
    let objects: Vec<(&str, [f64; 4])> = detections.iter().map(|d| (d.label.as_str(), d.bbox)).collect();
    let found = stacked::pairs(&objects)
        .into_iter()
        .map(|(top, below)| (detections[top].label.clone(), detections[below].label.clone()))
        .collect();
    let state = world.state();
    let seen: BTreeSet<&str> = detections.iter().map(|d| d.label.as_str()).collect();
    let truth = state
        .objects
        .iter()
        .filter(|o| seen.contains(o.name.as_str()))
        .filter_map(|o| {
            let below = state.object(o.rests_on.as_deref()?)?;
            seen.contains(below.name.as_str()).then(|| (o.name.clone(), below.name.clone()))
        })
        .collect();
    (found, truth)
}

#[test]
fn the_stacks_the_boxes_show_are_the_blocks_resting_on_blocks() {
    let dir = tempfile::tempdir().unwrap();
    let generated = lightplanner::generate::generate(60, 5, dir.path()).unwrap();
    let scenes: Vec<_> =
        shipped().into_iter().map(|t| t.scene).chain(generated.into_iter().map(|g| g.task.scene)).collect();
    let (mut stacks, mut checked) = (0, 0);
    for scene in &scenes {
        for seed in 0..3 {
            let world = World::new(scene, seed).unwrap();
            let (found, truth) = found_and_true(&world);
            // Labels repeat in a few scenes (two red blocks): the rule is checked where they do not.
            let detections = world.detect_ground_truth("block");
            let labels: BTreeSet<&str> = detections.iter().map(|d| d.label.as_str()).collect();
            if labels.len() != detections.len() {
                continue;
            }
            assert_eq!(found, truth, "scene {} seed {seed}", scene.name);
            stacks += truth.len();
            checked += 1;
        }
    }
    assert!(checked > 150 && stacks >= 10, "{checked} scenes checked, {stacks} stacks among them");
}
