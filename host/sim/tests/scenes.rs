//! Shipped scenes and scene validation.

mod common;

use common::*;
use lightplanner_sim::arm::validate_move;
use lightplanner_sim::{Category, ObjectSpec, Pose, Scene, SimError, World};

fn shipped() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(scenes_dir())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_str().and_then(|n| n.strip_suffix(".json")).map(String::from))
        .collect();
    names.sort();
    names
}

#[test]
fn at_least_three_scenes_ship() {
    assert!(shipped().len() >= 3, "{:?}", shipped());
}

#[test]
fn every_shipped_object_is_in_view_and_in_reach() {
    for name in shipped() {
        let scene = scene(&name);
        assert_eq!(scene.name, name, "scene name matches the file stem");
        // A mobile scene is checked site by site, with the base docked at each.
        let sites: Vec<Option<String>> = if scene.sites.is_empty() {
            vec![None]
        } else {
            scene.sites.iter().map(|s| Some(s.name.clone())).collect()
        };
        for (seed, site) in [0, 1, 2, 3, 42].into_iter().flat_map(|seed| sites.iter().map(move |s| (seed, s))) {
            let mut w = World::new(&scene, seed).unwrap_or_else(|e| panic!("{name} seed {seed}: {e}"));
            if let Some(site) = site {
                w.navigate(site).unwrap();
            }
            let s = w.state();
            for o in s.objects.iter().filter(|o| site.is_none() || o.site == *site) {
                let hidden = o
                    .inside
                    .as_ref()
                    .is_some_and(|c| !s.drawer_open(c) && s.object(c).unwrap().category == Category::Drawer);
                let dets = w.detect_ground_truth(&o.name);
                let d = dets.iter().find(|d| d.label == o.name);
                if hidden {
                    assert!(d.is_none(), "{name}/{}: hidden in a closed drawer", o.id);
                    continue;
                }
                let d = d.unwrap_or_else(|| panic!("{name} seed {seed}: '{}' not detected", o.name));
                let b = d.bbox;
                assert!(
                    b[0] > 1.0 && b[1] > 1.0 && b[2] < 638.0 && b[3] < 478.0,
                    "{name} seed {seed}: '{}' clipped: {b:?}",
                    o.name
                );
                let top = o.position[2] + o.shape.height();
                validate_move(&Pose::down(o.position[0], o.position[1], top + 0.10), 0.2)
                    .unwrap_or_else(|e| panic!("{name}: '{}' out of reach: {e}", o.name));
                if o.category == Category::Drawer {
                    let h = w.detect_ground_truth("handle");
                    assert_eq!(h.len(), 1, "{name}: one drawer handle visible");
                    let hb = h[0].bbox;
                    assert!(hb[0] > 1.0 && hb[1] > 1.0 && hb[2] < 638.0 && hb[3] < 478.0);
                }
            }
        }
    }
}

#[test]
fn scene_files_match_the_schema_fields() {
    let schema: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(scenes_dir().join("../../schemas/scene.schema.json")).unwrap())
            .unwrap();
    assert_eq!(schema["$schema"], "https://json-schema.org/draft/2020-12/schema");
    let props = schema["$defs"]["object"]["properties"].as_object().unwrap();
    let full = ObjectSpec {
        id: "a".into(),
        name: "a".into(),
        category: Category::Drawer,
        color: "red".into(),
        size: Some([0.1; 3]),
        radius: Some(0.1),
        height: Some(0.1),
        x: 0.0,
        y: 0.0,
        z: Some(0.0),
        yaw: 0.0,
        inside: Some("b".into()),
        travel: Some(0.05),
        open: Some(true),
        pressed: Some(true),
        clean: Some(true),
        site: Some("s".into()),
        face_id: Some("f".into()),
        walks_to: Some("s".into()),
    };
    let v = serde_json::to_value(&full).unwrap();
    let mut rust: Vec<&String> = v.as_object().unwrap().keys().collect();
    let mut json: Vec<&String> = props.keys().collect();
    rust.sort();
    json.sort();
    assert_eq!(rust, json, "schema properties and ObjectSpec fields agree");
    assert_eq!(schema["$defs"]["object"]["additionalProperties"], false);
}

fn err(objects: &str) -> String {
    let text = format!(r#"{{"name":"bad","objects":[{objects}]}}"#);
    match Scene::from_json_str(&text).and_then(|s| World::new(&s, 0)) {
        Err(SimError::InvalidScene(m)) => m,
        other => panic!("expected InvalidScene for {objects}, got {other:?}"),
    }
}

#[test]
fn invalid_scenes_are_refused_with_the_reason() {
    let a = block("red_block", 0.04, 0.2, 0.0);
    assert!(err(&format!("{a},{a}")).contains("earlier object"));
    // Settling in file order stacks an object dropped onto an earlier one; a `z` that says
    // otherwise (here: both on the table, interpenetrating) is refused.
    let through =
        r#"{"id":"b","name":"b","category":"block","color":"red","size":[0.04,0.04,0.04],"x":0.21,"y":0,"z":0}"#;
    assert!(err(&format!("{a},{through}")).contains("would rest at 0.040"));
    let floating =
        r#"{"id":"b","name":"b","category":"block","color":"red","size":[0.04,0.04,0.04],"x":0.3,"y":0,"z":0.1}"#;
    assert!(err(floating).contains("`z`"));
    let inside = format!(
        r#"{a},{{"id":"b","name":"b","category":"block","color":"red","size":[0.02,0.02,0.02],"x":0.3,"y":0,"inside":"red_block"}}"#
    );
    assert!(err(&inside).contains("not a bowl, box or drawer"));
    assert!(err(r#"{"id":"b","name":"b","category":"bowl","color":"red","radius":0.05,"height":0.05,"x":0.3,"y":0,"travel":0.05}"#).contains("`travel`"));
    assert!(
        err(r#"{"id":"b","name":"b","category":"block","color":"red","size":[0.04,0.04],"x":0.3,"y":0}"#)
            .contains("size")
    );
    assert!(
        err(r#"{"id":"b","name":"b","category":"stain","color":"brown","size":[0.04,0.04,0.02],"x":0.3,"y":0}"#)
            .contains("flat")
    );
    let on_edge = format!(
        r#"{a},{{"id":"b","name":"b","category":"block","color":"red","size":[0.04,0.04,0.04],"x":0.2,"y":0.025,"z":0.04}}"#
    );
    assert!(err(&on_edge).contains("topple"));
}
