//! The benchmark: a suite of tasks run for several trials (perturbation seeds) through the
//! real planner and skill path, each episode judged from the simulator's event log
//! ([`judge`]), aggregated into the paper's SR / CR table by category and horizon
//! ([`report`]), with plots ([`plot`]). Episodes are written one file each as they finish, so
//! an interrupted run continues where it stopped.

pub mod judge;
pub mod plot;
pub mod report;

use crate::catalog::{self, Location};
use crate::diagnostic::Diagnostic;
use crate::planner::{EndReason, Observer, Summary};
use crate::robot::Robot;
use crate::task::{HorizonClass, Task, TaskCategory};
use crate::trace::{Event, PhaseTimes};
use judge::{ExecutedStep, Failure};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// A named set of tasks.
#[derive(Debug)]
pub struct Suite {
    /// Its name (`lightplan-sim`) or folder.
    pub name: String,
    /// The tasks, sorted by name.
    pub tasks: Vec<Task>,
}

/// Why a suite could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    /// Neither a built-in suite nor a folder.
    #[error("'{0}' is not a built-in suite ({1}) or a folder of task files")]
    Unknown(String, String),
    /// The folder could not be read.
    #[error("{0}: {1}")]
    Io(String, std::io::Error),
    /// A task in it is broken.
    #[error(transparent)]
    Task(#[from] Diagnostic),
    /// No task files.
    #[error("suite '{0}' has no task files")]
    Empty(String),
}

/// Names of the shipped suites: the folders of `tasks/` holding task files (not `scenes`, nor
/// `bank`, the worked examples).
pub fn builtin_suites() -> Vec<String> {
    let names: std::collections::BTreeSet<String> = catalog::builtin_files("tasks/")
        .filter_map(|p| {
            let rest = p.strip_prefix("tasks/")?;
            let (dir, file) = rest.split_once('/')?;
            (!["scenes", "bank"].contains(&dir) && file.ends_with(".json") && !file.contains('/'))
                .then(|| dir.to_string())
        })
        .collect();
    names.into_iter().collect()
}

impl Suite {
    /// A built-in suite by name, or a folder of task files.
    pub fn load(reference: &str) -> Result<Suite, SuiteError> {
        let prefix = format!("tasks/{reference}/");
        let mut locations: Vec<Location> = if builtin_suites().iter().any(|s| s == reference) {
            catalog::builtin_files(&prefix)
                .filter(|p| p.ends_with(".json") && !p[prefix.len()..].contains('/'))
                .map(|p| Location::Builtin(p.to_string()))
                .collect()
        } else if Path::new(reference).is_dir() {
            let entries = std::fs::read_dir(reference).map_err(|e| SuiteError::Io(reference.to_string(), e))?;
            entries
                .filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "json"))
                .map(Location::Disk)
                .collect()
        } else {
            return Err(SuiteError::Unknown(reference.to_string(), builtin_suites().join(", ")));
        };
        locations.sort_by_key(|l| l.to_string());
        let mut tasks = locations.iter().map(Task::load_from).collect::<Result<Vec<_>, _>>()?;
        if tasks.is_empty() {
            return Err(SuiteError::Empty(reference.to_string()));
        }
        tasks.sort_by(|a, b| a.name().cmp(b.name()));
        Ok(Suite { name: reference.to_string(), tasks })
    }
}

/// A planner switch turned off, as in the paper's Table IV.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Ablation {
    /// Static skill templates: the model names the object, the host fills the first box.
    DynamicSkills,
    /// No reasoning section: the action only.
    Reasoning,
    /// The full history instead of the compact memory.
    Memory,
    /// Detections without the derived area / centre.
    Derived,
    /// The built-in one-shot example instead of worked examples retrieved per task.
    Examples,
    /// No feasibility check: infeasible calls are offered by the grammar and run (and fail).
    Feasibility,
    /// The plan written first flipped: on where it was off, off where it was on.
    Plan,
    /// Choice by likelihood flipped: `--choose score` (at most
    /// [`crate::planner::DEFAULT_CHOOSE_MAX`] calls) where it was greedy, greedy where it scored.
    Choice,
}

impl Ablation {
    /// Turn this feature off in `options` (flip it, for the plan and the choice).
    pub fn apply(self, options: &mut crate::planner::RunOptions) {
        match self {
            Ablation::DynamicSkills => options.static_skills = true,
            Ablation::Reasoning => options.reasoning = false,
            Ablation::Memory => options.memory = crate::memory::MemoryMode::Full,
            Ablation::Derived => options.derived = false,
            Ablation::Examples => options.bank = Some(std::sync::Arc::new(crate::examples::Bank::empty())),
            Ablation::Feasibility => options.feasible_only = false,
            Ablation::Plan => options.plan = !options.plan,
            Ablation::Choice => {
                options.choose_max = if options.choose_max == 0 { crate::planner::DEFAULT_CHOOSE_MAX } else { 0 }
            }
        }
    }
}

/// The time of one step, split by phase (milliseconds).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StepCost {
    /// Planner step number.
    pub step: usize,
    /// Prompt prefill.
    pub prefill_ms: f64,
    /// Token generation.
    pub decode_ms: f64,
    /// Skill execution.
    pub skill_ms: f64,
    /// Everything else (parsing, validation).
    pub other_ms: f64,
    /// Tokens generated.
    pub tokens: usize,
}

/// One judged episode: a task at one seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// Task name.
    pub task: String,
    /// Simple or dynamic.
    pub category: TaskCategory,
    /// Short, medium or long.
    pub horizon: HorizonClass,
    /// Perturbation seed.
    pub seed: u64,
    /// SR for this episode.
    pub success: bool,
    /// Subgoals reached before the first failure.
    pub completed: usize,
    /// Chain length.
    pub length: usize,
    /// CR.
    pub completion_rate: f64,
    /// The first failure.
    pub failure: Option<Failure>,
    /// Why the planner stopped.
    pub end: EndReason,
    /// Model calls.
    pub steps: usize,
    /// Executed skill calls.
    pub actions: usize,
    /// Replies that moved nothing: unparsable, unknown skill, schema violation.
    pub invalid_actions: usize,
    /// Retries after an invalid reply.
    pub retries: usize,
    /// Valid calls refused as infeasible now (cause `infeasible`): never executed, so not
    /// failures (the paper counts none: such an action would have run and failed there).
    #[serde(default)]
    pub refusals: usize,
    /// Detections that found nothing.
    pub empty_detections: usize,
    /// Tokens generated.
    pub tokens: usize,
    /// Per-step cost.
    pub step_costs: Vec<StepCost>,
    /// Phase totals.
    pub times: PhaseTimes,
    /// Wall-clock milliseconds.
    pub wall_ms: f64,
    /// Peak resident set of the process that ran it, in MiB, when it ended: a resumed run's
    /// report takes the largest over its episodes, not only its own process's (which may have
    /// run none). Absent in files from before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_rss_mib: Option<f64>,
}

/// Peak resident set of this process in MiB (Linux `VmHWM`), for benchmarks.
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Watches a planner run for the judge: what each executed step did in the simulator.
pub struct EpisodeObserver<'a> {
    robot: &'a Robot,
    events_seen: usize,
    pending: Option<(String, Option<String>)>,
    /// Executed steps, in order.
    pub steps: Vec<ExecutedStep>,
    /// Invalid replies.
    pub invalid: usize,
    /// Empty detections.
    pub empty_detections: usize,
    /// Per-step costs.
    pub costs: Vec<StepCost>,
    tokens: usize,
    inner: &'a mut dyn Observer,
}

impl<'a> EpisodeObserver<'a> {
    /// Watch a run on `robot`, passing everything on to `inner`.
    pub fn new(robot: &'a Robot, inner: &'a mut dyn Observer) -> Self {
        let events_seen = robot.world_state().map(|s| s.events.len()).unwrap_or(0);
        Self {
            robot,
            events_seen,
            pending: None,
            steps: Vec::new(),
            invalid: 0,
            empty_detections: 0,
            costs: Vec::new(),
            tokens: 0,
            inner,
        }
    }
}

impl Observer for EpisodeObserver<'_> {
    fn token(&mut self, text: &str) {
        self.inner.token(text);
    }

    fn event(&mut self, event: &Event) {
        match event {
            Event::ModelOutput { tokens, .. } => self.tokens = tokens.unwrap_or(0),
            Event::Action { action, valid, .. } => {
                if !valid {
                    self.invalid += 1;
                }
                self.pending = action.as_ref().map(|a| {
                    let query = a.arguments.get("object").and_then(Value::as_str).map(str::to_string);
                    (a.name.clone(), query)
                });
            }
            Event::Outcome { step, outcome, executed, times } => {
                self.costs.push(StepCost {
                    step: *step,
                    prefill_ms: times.prefill_ms,
                    decode_ms: times.decode_ms,
                    skill_ms: times.skill_ms,
                    other_ms: times.parse_ms + times.validate_ms,
                    tokens: self.tokens,
                });
                let pending = self.pending.take();
                if *executed && let Some((skill, query)) = pending {
                    let log = self.robot.world_state().map(|s| s.events).unwrap_or_default();
                    let events = log.iter().skip(self.events_seen).map(|e| e.kind.clone()).collect();
                    self.events_seen = log.len();
                    let role = self.robot.role(&skill);
                    let detection = role == crate::annotation::Role::Detection;
                    let found = outcome.result.as_ref().and_then(Value::as_array).map_or(0, Vec::len);
                    if detection && found == 0 {
                        self.empty_detections += 1;
                    }
                    let success = outcome.is_success() && !(detection && found == 0);
                    self.steps.push(ExecutedStep { step: *step, skill, role, query, success, events });
                }
            }
            _ => {}
        }
        self.inner.event(event);
    }

    fn should_stop(&self) -> bool {
        self.inner.should_stop()
    }
}

impl Episode {
    /// Judge a finished run.
    pub fn judge(task: &Task, seed: u64, summary: &Summary, watched: &EpisodeObserver<'_>) -> Episode {
        let verdict = judge::judge(task, &watched.steps, summary.end, summary.goal.as_ref());
        Episode {
            task: task.name().to_string(),
            category: task.spec.category,
            horizon: task.horizon_class(),
            seed,
            success: verdict.success,
            completed: verdict.completed,
            length: verdict.length,
            completion_rate: verdict.completion_rate,
            failure: verdict.failure,
            end: summary.end,
            steps: summary.steps,
            actions: summary.actions,
            invalid_actions: watched.invalid,
            retries: summary.retries,
            refusals: summary.refusals,
            empty_detections: watched.empty_detections,
            tokens: watched.costs.iter().map(|c| c.tokens).sum(),
            step_costs: watched.costs.clone(),
            times: summary.times,
            wall_ms: summary.wall_ms,
            peak_rss_mib: peak_rss_mib(),
        }
    }

    /// The file an episode is stored in under a run's `episodes/` folder.
    pub fn file_name(task: &str, seed: u64) -> String {
        format!("{task}.seed{seed}.json")
    }
}

/// Settings a run's configuration records that change only its speed, never a reply (a
/// drafter's greedy replies are the model's own): a run resumes across them.
const SPEED_ONLY: [&str; 1] = ["draft"];

/// A configuration without its [`SPEED_ONLY`] settings: what two runs must share to be one.
fn identity(config: &Value) -> Value {
    let mut config = config.clone();
    if let Some(map) = config.as_object_mut() {
        for key in SPEED_ONLY {
            map.remove(key);
        }
    }
    config
}

/// The results folder of a run: `config.json`, `episodes/`, `traces/`, `summary.json`, plots.
#[derive(Debug, Clone)]
pub struct OutDir {
    /// Its root.
    pub root: PathBuf,
}

impl OutDir {
    /// Create (or reopen) `root`; a different configuration already there is an error, so a
    /// resumed run never mixes two settings.
    pub fn open(root: &Path, config: &Value) -> Result<Self, Diagnostic> {
        for sub in ["episodes", "traces"] {
            let dir = root.join(sub);
            std::fs::create_dir_all(&dir)
                .map_err(|e| Diagnostic::file(dir.display(), format!("cannot create: {e}")))?;
        }
        let path = root.join("config.json");
        match std::fs::read_to_string(&path) {
            Ok(text) => {
                let old: Value = serde_json::from_str(&text)
                    .map_err(|e| Diagnostic::file(path.display(), format!("not valid JSON: {e}")))?;
                if identity(&old) != identity(config) {
                    return Err(Diagnostic::file(
                        path.display(),
                        format!(
                            "{} holds a run with another configuration ({old}); resume it with the same options or use another --out",
                            root.display()
                        ),
                    ));
                }
            }
            Err(_) => write_atomic(&path, &serde_json::to_vec_pretty(config).expect("config serializes"))?,
        }
        Ok(Self { root: root.to_path_buf() })
    }

    /// A finished episode from an earlier, interrupted run.
    pub fn finished(&self, task: &str, seed: u64) -> Option<Episode> {
        let text = std::fs::read_to_string(self.root.join("episodes").join(Episode::file_name(task, seed))).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// Store a finished episode (atomically: a crash leaves either nothing or the whole file).
    pub fn save(&self, episode: &Episode) -> Result<(), Diagnostic> {
        let path = self.root.join("episodes").join(Episode::file_name(&episode.task, episode.seed));
        write_atomic(&path, &serde_json::to_vec_pretty(episode).expect("episode serializes"))
    }

    /// Where an episode's trace goes.
    pub fn trace(&self, task: &str, seed: u64) -> PathBuf {
        self.root.join("traces").join(format!("{task}.seed{seed}.jsonl"))
    }
}

/// Write `bytes` to `path` through a temporary file and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), Diagnostic> {
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| Diagnostic::file(path.display(), format!("cannot write: {e}")))
}
