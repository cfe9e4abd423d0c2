//! The loaders on the shipped files, edited: tasks, scenes (and the world built from them),
//! robot profiles, pack manifests and skill schemas. None panics; a refusal names the file it
//! read; a profile that loads keeps a workspace an arm can be held to (finite, ordered bounds,
//! a positive speed cap).

use super::{apply, corpus, edits, fuzz, odd_value, replace_node};
use lightplanner::capability::sim::{SimBackend, load_scene};
use lightplanner::catalog::Location;
use lightplanner::pack::manifest::PackManifest;
use lightplanner::robot::profile::RobotProfile;
use lightplanner::schema::SkillSchema;
use lightplanner::task::Task;
use proptest::prelude::*;
use serde_json::Value;

/// A shipped file edited as text, or (for JSON) one of its values replaced or removed.
fn mutated(files: Vec<(String, String)>, json: bool) -> impl Strategy<Value = (String, String)> {
    let files = std::sync::Arc::new(files);
    let n = files.len();
    let text_edit = {
        let files = files.clone();
        (0..n, edits()).prop_map(move |(i, e)| (files[i].0.clone(), apply(&files[i].1, &e)))
    };
    let value_edit = (0..n, any::<usize>(), odd_value(), any::<bool>()).prop_map(move |(i, at, by, drop)| {
        let (name, text) = &files[i];
        match serde_json::from_str::<Value>(text) {
            Ok(mut value) if json => {
                replace_node(&mut value, at, by, drop);
                (name.clone(), serde_json::to_string_pretty(&value).unwrap())
            }
            _ => (name.clone(), text.clone()),
        }
    });
    prop_oneof![text_edit, value_edit]
}

/// A refusal must name the file it read (shown with `LIGHTPLANNER_FUZZ_SHOW=1`).
fn refused(e: &dyn std::fmt::Display, path: &std::path::Path) -> Result<&'static str, TestCaseError> {
    if std::env::var_os("LIGHTPLANNER_FUZZ_SHOW").is_some() {
        eprintln!("{e}");
    }
    prop_assert!(e.to_string().contains(&path.display().to_string()), "{e}");
    Ok("refused")
}

fn write(dir: &std::path::Path, name: &str, text: &str) -> std::path::PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn edited_tasks_load_or_are_refused_naming_the_file() {
    let mut files = super::corpus("tasks", "json");
    files.extend(super::corpus("tasks/mobile", "json"));
    fuzz("loaders/task", 5000, mutated(files, true), |(name, text)| {
        // Read as a built-in, so its scene is the embedded one.
        let location = Location::Builtin(format!("tasks/{name}"));
        Ok(match Task::from_text(&text, &location) {
            Ok(task) => {
                prop_assert!(!task.spec.name.is_empty());
                "loaded"
            }
            Err(e) => {
                prop_assert!(e.to_string().contains("tasks/") || e.to_string().contains("scenes/"), "{e}");
                "refused"
            }
        })
    });
}

#[test]
fn edited_scenes_load_and_build_a_world_or_are_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    fuzz("loaders/scene", 4000, (mutated(corpus("tasks/scenes", "json"), true), 0..4u64), |((name, text), seed)| {
        let path = write(dir.path(), &name, &text);
        Ok(match load_scene(&Location::Disk(path.clone())) {
            Ok(scene) => match SimBackend::new(&scene, seed) {
                Ok(_) => "world built",
                Err(_) => "world refused",
            },
            Err(e) => refused(&e, &path)?,
        })
    });
}

#[test]
fn edited_profiles_load_only_with_a_workspace_an_arm_can_be_held_to() {
    let dir = tempfile::tempdir().unwrap();
    fuzz("loaders/profile", 5000, mutated(corpus("robots", "toml"), false), |(name, text)| {
        let path = write(dir.path(), &name, &text);
        Ok(match RobotProfile::load(&Location::Disk(path.clone())) {
            Ok(profile) => {
                let s = &profile.safety;
                for [low, high] in [s.x, s.y, s.z] {
                    prop_assert!(low.is_finite() && high.is_finite() && low < high, "{s:?}");
                }
                prop_assert!(s.max_speed.is_finite() && s.max_speed > 0.0, "{s:?}");
                prop_assert!(s.reach.is_finite() && s.reach > 0.0, "{s:?}");
                "loaded"
            }
            Err(e) => refused(&e, &path)?,
        })
    });
}

#[test]
fn edited_pack_manifests_and_skill_schemas_load_or_are_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let packs: Vec<(String, String)> = ["tabletop", "mobile", "push", "measure", "point-at"]
        .iter()
        .map(|p| {
            (
                "pack.toml".to_string(),
                std::fs::read_to_string(crate::support::repo_root().join(format!("plugins/{p}/pack.toml"))).unwrap(),
            )
        })
        .collect();
    // A catalog as the repository lays it out: the pack folder beside the skill schemas.
    let pack_dir = dir.path().join("plugins/p");
    std::fs::create_dir_all(&pack_dir).unwrap();
    let skills = dir.path().join("schemas/skills");
    std::fs::create_dir_all(&skills).unwrap();
    for (name, text) in corpus("schemas/skills", "json") {
        std::fs::write(skills.join(name), text).unwrap();
    }
    fuzz("loaders/pack", 4000, mutated(packs, false), |(name, text)| {
        let path = write(&pack_dir, &name, &text);
        Ok(match PackManifest::load(&Location::Disk(path.clone())) {
            Ok(_) => "loaded",
            Err(e) => refused(&e, &path)?,
        })
    });
    let schemas = dir.path().join("schemas");
    fuzz(
        "loaders/schema",
        4000,
        (mutated(corpus("schemas/skills", "json"), true), super::odd_value()),
        |((name, text), args)| {
            let path = write(&schemas, &name, &text);
            let skill = name.trim_end_matches(".json");
            Ok(match SkillSchema::load(&Location::Disk(path.clone()), skill) {
                Ok(schema) => {
                    // A schema that loads validates anything without panicking.
                    let _ = schema.validate(&args);
                    let _ = schema.validate(&serde_json::json!({"object": args, "box": [1, 2, 3, 4]}));
                    "loaded"
                }
                Err(e) => refused(&e, &path)?,
            })
        },
    );
}
