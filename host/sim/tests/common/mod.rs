//! Shared helpers for the integration tests: scene loading and box lookup. The skill motion
//! protocols themselves are `lightplanner_sim::protocols`.
#![allow(dead_code)]

use std::path::PathBuf;

use lightplanner_sim::{Scene, World};

/// The shipped scene folder.
pub fn scenes_dir() -> PathBuf {
    // At run time (cargo sets it for the test process): a binary reused from a checkout elsewhere
    // sharing the target directory must still read this checkout.
    let manifest =
        std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from);
    manifest.join("../../tasks/scenes")
}

/// Loads a shipped scene by stem.
pub fn scene(name: &str) -> Scene {
    Scene::load(&scenes_dir().join(format!("{name}.json"))).expect("scene loads")
}

/// A world on a shipped scene.
pub fn world(name: &str, seed: u64) -> World {
    World::new(&scene(name), seed).expect("world builds")
}

/// A world from a list of object JSON values.
pub fn custom(objects: &str) -> World {
    let text = format!(r#"{{"name":"custom","objects":[{objects}]}}"#);
    World::new(&Scene::from_json_str(&text).expect("custom scene parses"), 0).expect("custom world builds")
}

/// A block JSON object.
pub fn block(id: &str, size: f64, x: f64, y: f64) -> String {
    let color = id.split('_').next().unwrap_or("red");
    format!(
        r#"{{"id":"{id}","name":"{} block","category":"block","color":"{color}","size":[{size},{size},{size}],"x":{x},"y":{y}}}"#,
        color
    )
}

/// The box of the detection labelled `label` among the results of `query`.
pub fn bbox(w: &mut World, query: &str, label: &str) -> [f64; 4] {
    let dets = w.detect(query);
    dets.iter()
        .find(|d| d.label == label)
        .unwrap_or_else(|| panic!("no '{label}' among detections of '{query}': {dets:?}"))
        .bbox
}

/// Shifts a box by (du, dv) pixels.
pub fn shifted(b: [f64; 4], du: f64, dv: f64) -> [f64; 4] {
    [b[0] + du, b[1] + dv, b[2] + du, b[3] + dv]
}
