//! Memory stays bounded in compact mode and grows in full mode.

use super::*;
use lightplanner::model::scripted::ScriptedModel;
use lightplanner::oracle::SimTruth;
use serde_json::json;

fn memories(task: &Task, mode: MemoryMode) -> Vec<String> {
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    let mut model = ScriptedModel::new(task, Box::new(SimTruth(&robot)));
    let mut rec = Recorder::default();
    let s = Planner::new(&robot, task, options(task, mode), None).run(&mut model, &mut rec).unwrap();
    assert!(s.success, "{s:?}");
    rec.events
        .iter()
        .filter_map(|e| match e {
            Event::Prompt { memory, .. } => Some(memory.clone()),
            _ => None,
        })
        .collect()
}

/// The memory without its listing of the latest detection (whose size is the number of boxes
/// that detection returned, not a function of the step count).
fn without_listing(memory: &str) -> usize {
    memory.split("Latest detection").next().unwrap().chars().count()
}

/// On every shipped task of 8 or more steps: compact memory at step 8 is within 20% of step 2
/// apart from the detection listing (which is one line per box of the latest detection, so
/// bounded by the scene), and full memory more than doubles.
#[test]
fn compact_memory_does_not_grow_with_the_step_count_and_full_memory_does() {
    let mut long = 0;
    for task in lightplanner::task::builtin().unwrap().iter().filter(|t| t.spec.plan.len() >= 8) {
        long += 1;
        let compact = memories(task, MemoryMode::Compact);
        let (two, eight) = (without_listing(&compact[1]) as f64, without_listing(&compact[7]) as f64);
        let total: Vec<usize> = compact.iter().map(|m| m.chars().count()).collect();
        eprintln!(
            "{}: compact memory per step {total:?}; without the listing, step 2 {two}, step 8 {eight}",
            task.name()
        );
        assert!((eight - two).abs() <= 0.2 * two, "{}: step 2 {two} chars, step 8 {eight}", task.name());
        let boxes = task.scene.objects.len() + 2;
        let bound = 650 + 90 * boxes;
        assert!(total.iter().all(|&n| n <= bound), "{}: {total:?} exceeds {bound}", task.name());
        let full: Vec<usize> = memories(task, MemoryMode::Full).iter().map(|m| m.chars().count()).collect();
        assert!(full[7] > 2 * full[1], "{}: full memory does not grow: {full:?}", task.name());
    }
    assert!(long > 0, "no shipped task has 8 steps");
}

#[test]
fn compact_memory_is_bounded_over_13_steps() {
    let task = Task::load("sort-by-size").unwrap();
    let detect = action("2dDetection", json!({"object": "block"}));
    let replies: Vec<&str> = std::iter::repeat_n(detect.as_str(), 13).collect();
    let mut model = Canned::new(&replies);
    let (_, rec, _) = run_with(&task, &mut model, MemoryMode::Compact, None);
    let lengths: Vec<usize> = (2..=13).map(|s| rec.memory_at(s).len()).collect();
    let (min, max) = (*lengths.iter().min().unwrap(), *lengths.iter().max().unwrap());
    assert!(max as f64 <= 1.2 * min as f64, "compact memory grows: {lengths:?}");
    let memory = rec.memory_at(13);
    assert!(memory.contains("This is step 13"), "{memory}");
    assert!(memory.contains("area"), "derived attributes missing: {memory}");
}
