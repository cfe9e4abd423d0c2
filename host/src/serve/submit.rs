//! What a client may submit as a task: a shipped task by name, or a task as inline JSON naming
//! a built-in scene. Never a path on the server: a client that names `/etc/shadow` learns
//! nothing of it, and a FIFO or `/dev/zero` cannot freeze or fill the server
//! (docs/reliability.md row 15). An operator may allow one folder (`serve --task-dir`): a name
//! there is resolved inside it, symlinks included, and read only when it is a regular file of
//! at most [`crate::catalog::MAX_TEXT_BYTES`].

use super::ServeError;
use crate::catalog::{self, Location};
use crate::task::Task;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// How `POST /tasks` reads its `task` field.
#[derive(Debug, Clone, Default)]
pub struct SubmitRules {
    /// The one folder tasks may be read from by name (`--task-dir`), canonical.
    pub task_dir: Option<PathBuf>,
}

impl SubmitRules {
    /// Rules allowing `task_dir` (when given) besides shipped names and inline tasks.
    pub fn new(task_dir: Option<&Path>) -> std::io::Result<Self> {
        let task_dir = task_dir.map(Path::canonicalize).transpose()?;
        if let Some(dir) = &task_dir
            && !dir.is_dir()
        {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("{} is not a folder", dir.display()),
            ));
        }
        Ok(Self { task_dir })
    }

    /// The task `field` names, loaded and checked, and how the record shows it.
    pub fn resolve(&self, field: &Value) -> Result<(Task, String), ServeError> {
        match field {
            Value::String(name) => self.by_name(name).map(|task| (task, name.clone())),
            Value::Object(_) => {
                let name = field.get("name").and_then(Value::as_str).unwrap_or_default();
                if !crate::pack::manifest::valid_name(name) {
                    return Err(refused("an inline task needs a \"name\" of lowercase letters, digits and '-'"));
                }
                let scene = field.get("scene").and_then(Value::as_str).unwrap_or_default();
                if catalog::is_path(scene) {
                    return Err(refused(format!(
                        "inline task '{name}': scene '{scene}' is a path; an inline task names a built-in scene ({})",
                        catalog::builtin_scenes().join(", ")
                    )));
                }
                let location = Location::Disk(PathBuf::from(format!("<inline>/{name}.json")));
                let task = Task::from_text(&field.to_string(), &location).map_err(|e| refused(e.to_string()))?;
                Ok((task, format!("<inline> {name}")))
            }
            _ => Err(refused("\"task\" is a shipped task's name or a task object")),
        }
    }

    fn by_name(&self, name: &str) -> Result<Task, ServeError> {
        let shipped = format!("tasks/{name}.json");
        if !name.ends_with(".json") && catalog::builtin_file(&shipped).is_some() {
            return Task::load_from(&Location::Builtin(shipped)).map_err(|e| refused(e.to_string()));
        }
        let Some(dir) = &self.task_dir else {
            let why = if catalog::is_path(name) {
                "is a path: the server takes a shipped task's name or a task as inline JSON (an operator can allow a \
                 folder with `serve --task-dir`)"
                    .to_string()
            } else {
                format!("is not a built-in task ({})", crate::task::builtin_tasks().join(", "))
            };
            return Err(refused(format!("task '{name}' {why}")));
        };
        let file = inside(dir, name).map_err(|why| refused(format!("task '{name}': {why}")))?;
        // The task's own scene path must stay in the folder too.
        let text = Location::Disk(file.clone()).read_text().map_err(|e| refused(format!("task '{name}': {e}")))?;
        let scene = serde_json::from_str::<Value>(&text)
            .ok()
            .and_then(|v| v.get("scene").and_then(Value::as_str).map(str::to_string))
            .unwrap_or_default();
        if catalog::is_path(&scene) {
            let beside = file.parent().unwrap_or(dir).join(&scene);
            let real = beside.canonicalize().map_err(|_| refused(format!("task '{name}': scene: no such file")))?;
            if !real.starts_with(dir) || !real.is_file() {
                return Err(refused(format!(
                    "task '{name}': scene '{scene}' is not a regular file of the task folder"
                )));
            }
        }
        Task::from_text(&text, &Location::Disk(file)).map_err(|e| refused(e.to_string()))
    }
}

/// A task from a bare instruction in a built-in scene (no goal to judge: it ends when the model
/// calls the finishing skill), and how the record shows it.
pub fn free_text(instruction: &str, scene: &str) -> Result<(Task, String), ServeError> {
    if catalog::is_path(scene) {
        return Err(refused(format!(
            "scene '{scene}' is a path; name a built-in scene ({})",
            catalog::builtin_scenes().join(", ")
        )));
    }
    let location = catalog::scene(scene).ok_or_else(|| {
        refused(format!("scene '{scene}' is not a built-in scene ({})", catalog::builtin_scenes().join(", ")))
    })?;
    let task = Task::adhoc(instruction, location).map_err(|e| refused(e.to_string()))?;
    let shown = format!("<instruction> {}", task.spec.instruction);
    Ok((task, shown))
}

fn refused(why: impl Into<String>) -> ServeError {
    ServeError::Refused(why.into())
}

/// `rel` inside `dir` (canonical), symlinks resolved, as a regular file: the path, or why not.
/// The message never says more about a file outside than that it is outside.
fn inside(dir: &Path, rel: &str) -> Result<PathBuf, String> {
    let path = Path::new(rel);
    if path.has_root() || path.components().any(|c| !matches!(c, std::path::Component::Normal(_))) {
        return Err(
            "name a file of the task folder by a relative path without '..' (absolute paths are refused)".into()
        );
    }
    let joined = dir.join(path);
    let real = joined.canonicalize().map_err(|_| "no such file in the task folder".to_string())?;
    if !real.starts_with(dir) {
        return Err("leads outside the task folder".into());
    }
    if !real.is_file() {
        return Err("not a regular file".into());
    }
    Ok(real)
}
