//! `lightplanner generate-tasks`: tasks over random scenes, from templates covering the chains
//! the tabletop skills allow, simple and dynamic, each with goals the simulator judges and a
//! reference plan the oracle proves at two seeds. They never repeat the shipped suites: a
//! generated scene's layout is new, and no generated task has an action order of the unseen
//! split (`lightplan-sim-unseen`), which stays unseen.
//!
//! The worked examples the planner retrieves ([`crate::examples`]) are built from these tasks,
//! and so is the training set of `lightplanner dataset` ([`dataset`]).

pub mod bank;
pub mod dataset;
pub mod scene;
pub mod templates;

use crate::catalog::Location;
use crate::diagnostic::Diagnostic;
use crate::eval::{Suite, SuiteError};
use crate::task::Task;
use lightplanner_sim::World;
use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;
use serde_json::{Value, json};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// One generated task, checked and written.
#[derive(Debug, Clone)]
pub struct Generated {
    /// The task, loaded from its file (so it passed every task rule).
    pub task: Task,
    /// The template that made it.
    pub template: &'static str,
}

/// Why tasks could not be generated.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    /// A file could not be written or a task did not load.
    #[error(transparent)]
    File(#[from] Diagnostic),
    /// A shipped suite (what generated tasks must differ from) did not load.
    #[error(transparent)]
    Suite(#[from] SuiteError),
    /// A generated task's robot did not load.
    #[error(transparent)]
    Robot(#[from] crate::robot::LoadError),
}

/// A task's action order: its plan's skills without the finishing step.
pub fn action_order(task: &Task) -> Vec<String> {
    task.spec.plan.iter().filter(|p| p.counts()).map(|p| p.skill.clone()).collect()
}

/// A scene's layout: what stands where (category, name, position to the centimetre).
pub type Layout = Vec<(String, String, i64, i64)>;

/// The layout of `scene`.
pub fn layout(scene: &lightplanner_sim::Scene) -> Layout {
    let mut out: Layout = scene
        .objects
        .iter()
        .map(|o| {
            (
                o.category.as_str().to_string(),
                o.name.clone(),
                (o.x * 100.0).round() as i64,
                (o.y * 100.0).round() as i64,
            )
        })
        .collect();
    out.sort();
    out
}

/// What generated tasks must not repeat: the shipped tasks' (layout, action order) pairs, and
/// every action order of the unseen split.
pub struct Shipped {
    pairs: BTreeSet<(Layout, Vec<String>)>,
    unseen_orders: BTreeSet<Vec<String>>,
}

impl Shipped {
    /// Read the shipped tasks and suites.
    pub fn load() -> Result<Self, GenerateError> {
        let mut pairs = BTreeSet::new();
        let mut tasks = crate::task::builtin()?;
        for suite in crate::eval::builtin_suites() {
            tasks.extend(Suite::load(&suite)?.tasks);
        }
        for t in &tasks {
            pairs.insert((layout(&t.scene), action_order(t)));
        }
        let unseen_orders = Suite::load("lightplan-sim-unseen")?.tasks.iter().map(action_order).collect();
        Ok(Self { pairs, unseen_orders })
    }

    /// Why `task` may not be generated, if it may not.
    pub fn clash(&self, task: &Task) -> Option<&'static str> {
        let order = action_order(task);
        if self.unseen_orders.contains(&order) {
            return Some("its action order is one of the unseen split's");
        }
        self.pairs.contains(&(layout(&task.scene), order)).then_some("a shipped task has its layout and action order")
    }
}

/// Generate `count` tasks from `seed` into `out` (task files, and their scenes in
/// `out/scenes/`); each is proven by the oracle at seeds 0 and 1 before it is kept.
pub fn generate(count: usize, seed: u64, out: &Path) -> Result<Vec<Generated>, GenerateError> {
    generate_from(&templates::all(), Turn::EachAttempt, count, seed, out)
}

/// When the rotation of templates moves on to the next one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Turn {
    /// After every attempt, made or not (how the committed bank was built: templates that
    /// often do not suit a scene make fewer tasks).
    EachAttempt,
    /// After every task made: the shares of the rotation are the shares of the tasks, so a
    /// template weighted 4 makes four times the tasks of one weighted 1 (the dataset's mix).
    EachTask,
}

/// [`generate`] drawing from `templates` in turn (a weighted rotation repeats some).
pub fn generate_from(
    templates: &[templates::Template],
    turn: Turn,
    count: usize,
    seed: u64,
    out: &Path,
) -> Result<Vec<Generated>, GenerateError> {
    let shipped = Shipped::load()?;
    let scenes = out.join("scenes");
    std::fs::create_dir_all(&scenes).map_err(|e| Diagnostic::file(scenes.display(), format!("cannot create: {e}")))?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut made = Vec::new();
    let mut attempt = 0u64;
    while made.len() < count && attempt < count as u64 * 40 {
        attempt += 1;
        let at = match turn {
            Turn::EachAttempt => attempt as usize,
            Turn::EachTask => made.len(),
        };
        let template = &templates[at % templates.len()];
        let name = format!("gen-{seed}-{attempt:05}-{}", template.name);
        let Some(scene) = scene::generate(&name, template.wants, seed.wrapping_mul(1_000_003).wrapping_add(attempt))
        else {
            tracing::debug!(name, "no scene fits");
            continue;
        };
        let Ok(world) = World::new(&scene.scene, 0) else { continue };
        let Some(task) = (template.make)(&scene, &world, &mut rng) else {
            tracing::debug!(name, "the template does not suit the scene");
            continue;
        };
        let scene_path = scenes.join(format!("{name}.json"));
        write_json(&scene_path, &scene.json)?;
        let length = task.plan.iter().filter(|s| s["skill"] != "taskFinish").count();
        let spec = json!({
            "name": name,
            "instruction": task.instruction,
            "scene": format!("scenes/{name}.json"),
            "category": task.category,
            "horizon": (2 * task.plan.len() + 4).max(8),
            "description": format!("Generated ({}), chain length {length}.", task.template),
            "goal": task.goal,
            "plan": task.plan,
        });
        let task_path = out.join(format!("{name}.json"));
        write_json(&task_path, &spec)?;
        let keep = match Task::load_from(&Location::Disk(task_path.clone())) {
            Ok(loaded) if shipped.clash(&loaded).is_none() && solved(&loaded) => Some(loaded),
            Ok(loaded) => {
                tracing::debug!(name, clash = ?shipped.clash(&loaded), "dropped: a clash, or the oracle fails");
                None
            }
            Err(e) => {
                tracing::debug!(name, %e, "dropped: the task does not load");
                None
            }
        };
        match keep {
            Some(loaded) => made.push(Generated { task: loaded, template: task.template }),
            None => {
                let _ = std::fs::remove_file(&task_path);
                let _ = std::fs::remove_file(&scene_path);
            }
        }
    }
    Ok(made)
}

/// Whether the oracle reaches the goal at seeds 0 and 1.
fn solved(task: &Task) -> bool {
    [0, 1].iter().all(|&seed| crate::oracle::solve(task, seed, task.robot()).is_ok_and(|r| r.success()))
}

fn write_json(path: &PathBuf, value: &Value) -> Result<(), Diagnostic> {
    let text = serde_json::to_string_pretty(value).expect("JSON serializes") + "\n";
    std::fs::write(path, text).map_err(|e| Diagnostic::file(path.display(), format!("cannot write: {e}")))
}
