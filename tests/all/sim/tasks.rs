//! Task files: valid against `schemas/task.schema.json`, loaded with their scenes by name from
//! the embedded catalog, covering every skill, both categories and all three horizons; broken
//! files rejected with errors naming the file and the field.

use super::shipped;
use crate::support::repo_root;
use lightplanner::catalog::Location;
use lightplanner::schema;
use lightplanner::task::{HorizonClass, Task, TaskCategory};
use serde_json::Value;
use std::collections::BTreeSet;

fn task_files() -> Vec<std::path::PathBuf> {
    let mut files: Vec<_> = std::fs::read_dir(repo_root().join("tasks"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    files
}

fn task_schema() -> jsonschema::Validator {
    let text = std::fs::read_to_string(repo_root().join("schemas/task.schema.json")).unwrap();
    let value: Value = serde_json::from_str(&text).unwrap();
    jsonschema::meta::validate(&value).expect("the task schema is a valid 2020-12 schema");
    schema::compile(&value).unwrap()
}

#[test]
fn every_task_file_is_valid_against_the_schema() {
    let validator = task_schema();
    let files = task_files();
    assert!(files.len() >= 10, "{files:?}");
    for file in files {
        let value: Value = serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
        let violations = schema::violations(&validator, &value);
        assert!(violations.is_empty(), "{}: {violations:?}", file.display());
    }
}

#[test]
fn the_schema_rejects_malformed_tasks() {
    let validator = task_schema();
    let good: Value =
        serde_json::from_str(&std::fs::read_to_string(repo_root().join("tasks/stack-red-on-blue.json")).unwrap())
            .unwrap();
    let broken = [
        ("/category", serde_json::json!("hard")),
        ("/goal/0", serde_json::json!({"on": ["red_block"]})),
        ("/goal/0", serde_json::json!({"on": ["a", "b"], "in": ["a", "b"]})),
        ("/plan/0", serde_json::json!({"skill": "2dDetection"})),
        ("/plan/1", serde_json::json!({"skill": "pick", "object": "red block"})),
        ("/plan/2", serde_json::json!({"skill": "put", "target": "blue_block"})),
        ("/plan/3", serde_json::json!({"skill": "taskFinish", "target": "x"})),
    ];
    for (pointer, value) in broken {
        let mut task = good.clone();
        *task.pointer_mut(pointer).unwrap() = value.clone();
        assert!(!schema::violations(&validator, &task).is_empty(), "{pointer} = {value} was accepted");
    }
}

#[test]
fn every_file_in_tasks_is_shipped_and_loads_by_name() {
    let names: BTreeSet<String> = shipped().iter().map(|t| t.name().to_string()).collect();
    let files: BTreeSet<String> =
        task_files().iter().map(|p| p.file_stem().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(names, files);
    for task in shipped() {
        assert!(matches!(task.location, Location::Builtin(_)), "{}", task.location);
        assert!(matches!(task.scene_location, Location::Builtin(_)), "{}", task.scene_location);
    }
}

#[test]
fn the_first_set_covers_skills_categories_and_horizons() {
    let tasks = shipped();
    let skills: BTreeSet<&str> = tasks.iter().flat_map(|t| t.skills()).collect();
    for skill in ["2dDetection", "pick", "put", "open", "close", "pushButton", "wipe", "taskFinish"] {
        assert!(skills.contains(skill), "no task uses {skill}");
    }
    for category in [TaskCategory::Simple, TaskCategory::Dynamic] {
        for class in [HorizonClass::Short, HorizonClass::Medium, HorizonClass::Long] {
            assert!(
                tasks.iter().any(|t| t.spec.category == category && t.horizon_class() == class),
                "no {category:?} {class:?} task"
            );
        }
    }
    for t in &tasks {
        assert!((2..=8).contains(&t.length()), "{}: length {}", t.name(), t.length());
        assert_eq!(t.spec.horizon, 2 * t.length() + 4, "{}: horizon convention", t.name());
    }
}

#[test]
fn dynamic_instructions_do_not_name_the_colour_of_what_is_acted_on() {
    for t in shipped().iter().filter(|t| t.spec.category == TaskCategory::Dynamic) {
        let instruction = t.spec.instruction.to_lowercase();
        for step in &t.spec.plan {
            let Some(object) = step.target.as_deref().and_then(|id| t.object(id)) else { continue };
            if object.category == lightplanner_sim::Category::Block {
                assert!(!instruction.contains(&object.color), "{}: names '{}'", t.name(), object.color);
            }
        }
    }
}

/// A task file in a temp folder, next to a copy of a shipped scene.
fn scratch(edit: impl FnOnce(&mut Value)) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(repo_root().join("tasks/scenes/blocks-basic.json"), dir.path().join("my-scene.json")).unwrap();
    let mut value: Value =
        serde_json::from_str(&std::fs::read_to_string(repo_root().join("tasks/stack-red-on-blue.json")).unwrap())
            .unwrap();
    value["name"] = "mine".into();
    value["scene"] = "my-scene.json".into();
    edit(&mut value);
    let path = dir.path().join("mine.json");
    std::fs::write(&path, serde_json::to_string_pretty(&value).unwrap()).unwrap();
    (dir, path)
}

fn load_error(edit: impl FnOnce(&mut Value)) -> String {
    let (_dir, path) = scratch(edit);
    let err = Task::load(path.to_str().unwrap()).expect_err("the task should be rejected");
    assert!(err.file.ends_with("mine.json"), "{err}");
    format!("{}: {}", err.field, err.reason)
}

#[test]
fn a_path_overrides_and_the_scene_resolves_next_to_the_task() {
    let (_dir, path) = scratch(|_| {});
    let task = Task::load(path.to_str().unwrap()).unwrap();
    assert!(matches!(&task.scene_location, Location::Disk(p) if p.ends_with("my-scene.json")));
    assert_eq!(task.length(), 3);
}

/// A change to a task file's JSON.
type Edit = Box<dyn FnOnce(&mut Value)>;

#[test]
fn broken_task_files_name_the_field() {
    let cases: Vec<(Edit, &str)> = vec![
        (Box::new(|v| v["plan"][1]["target"] = "ghost".into()), "plan[1].target"),
        (Box::new(|v| v["plan"][1]["colour"] = "red".into()), "plan[1]"),
        (Box::new(|v| v["goal"][0] = serde_json::json!({"under": ["a", "b"]})), "goal[0]"),
        (Box::new(|v| v["goal"][0] = serde_json::json!({"drawer_open": "red_block"})), "goal[0].drawer_open"),
        (Box::new(|v| v["plan"][0]["object"] = "spoon".into()), "plan[0].object"),
        (Box::new(|v| v["plan"][2]["skill"] = "pick".into()), "plan[2].holding"),
        (Box::new(|v| v["name"] = "other".into()), "name"),
        (Box::new(|v| v["horizon"] = 2.into()), "horizon"),
        (Box::new(|v| v["scene"] = "no-such-scene".into()), "scene"),
        (Box::new(|v| v["category"] = "hard".into()), "category"),
        (
            Box::new(|v| {
                v["plan"].as_array_mut().unwrap().remove(0);
            }),
            "plan[0].target",
        ),
        (
            Box::new(|v| {
                v["plan"].as_array_mut().unwrap().pop();
            }),
            "plan",
        ),
    ];
    for (edit, field) in cases {
        let message = load_error(edit);
        assert!(message.starts_with(field), "expected the error at {field}, got: {message}");
    }
}

#[test]
fn unknown_task_names_list_the_shipped_ones() {
    let err = Task::load("no-such-task").unwrap_err();
    assert!(err.reason.contains("stack-red-on-blue"), "{err}");
}
