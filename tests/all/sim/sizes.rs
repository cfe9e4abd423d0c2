//! A larger block is seen larger: "the largest block" in a shipped task means the block of the
//! largest size, and the planner can only tell it by box area (the paper's rule), so in every
//! shipped scene the noise-free boxes of the blocks on the table must rank them as their sizes
//! do, by at least the gap the task generator demands between two areas it compares. A yawed
//! cube's axis-aligned box grows by up to 2x: a 5 cm cube turned 0.4 rad showed a larger box than
//! the 6 cm cube beside it, and `unstack-then-two-stacks` could not be solved from its boxes.

use super::shipped;
use lightplanner::generate::templates::AREA_GAP;
use lightplanner::stacked;
use lightplanner_sim::{Category, World};
use std::collections::BTreeMap;

#[test]
fn in_every_shipped_scene_a_larger_block_has_the_larger_box() {
    let mut scenes = BTreeMap::new();
    for task in shipped() {
        scenes.entry(task.scene.name.clone()).or_insert(task.scene);
    }
    let mut wrong = Vec::new();
    let mut pairs = 0;
    for scene in scenes.values() {
        // Blocks on the table, by label (a label two blocks share is left out: "the red block"
        // names neither), with their largest edge.
        let mut labels: BTreeMap<&str, usize> = BTreeMap::new();
        for o in &scene.objects {
            *labels.entry(o.name.as_str()).or_default() += 1;
        }
        let edge: BTreeMap<&str, f64> = scene
            .objects
            .iter()
            .filter(|o| o.category == Category::Block && o.z.unwrap_or(0.0) == 0.0 && o.inside.is_none())
            .filter(|o| labels[o.name.as_str()] == 1)
            .filter_map(|o| Some((o.name.as_str(), o.size?.into_iter().fold(0.0, f64::max))))
            .collect();
        let world = World::new(scene, 0).unwrap();
        let seen: Vec<(String, f64)> = world
            .detect_ground_truth("block")
            .into_iter()
            .filter(|d| edge.contains_key(d.label.as_str()))
            .map(|d| (d.label, stacked::area(&d.bbox)))
            .collect();
        for (a, area_a) in &seen {
            for (b, area_b) in &seen {
                if edge[a.as_str()] > edge[b.as_str()] {
                    pairs += 1;
                    if area_a - area_b < AREA_GAP {
                        wrong.push(format!(
                            "{}: the {a} ({} m) shows {area_a} px², the {b} ({} m) {area_b} px²",
                            scene.name,
                            edge[a.as_str()],
                            edge[b.as_str()]
                        ));
                    }
                }
            }
        }
    }
    assert!(wrong.is_empty(), "a larger block's box is not the larger by {AREA_GAP} px²:\n{}", wrong.join("\n"));
    assert!(pairs >= 10, "only {pairs} pairs of blocks of different sizes compared");
}
