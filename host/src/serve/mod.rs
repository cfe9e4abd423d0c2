//! `lightplanner serve`: a long-running host for one robot with an HTTP JSON API.
//!
//! One worker thread owns the model (loaded once, its prefix cache kept warm across tasks) and
//! runs the submitted tasks one at a time — a robot does one thing at a time — each in a fresh
//! simulator world of the robot's profile. Everything a run emits (reasoning tokens, trace
//! events, the summary at the end) is appended to the task's record, which the API serves as a
//! status, a trace, and a server-sent event stream that replays the record from the start and
//! then follows it live. The HTTP side ([`api`]) never blocks on the planner.

pub mod api;
pub mod approval;
pub mod console;
pub mod guard;
pub mod listen;
pub mod packs;
mod recorder;
mod restart;
pub mod submit;

use crate::model::{ModelError, Source};
use crate::planner::grammar::Constrain;
use crate::planner::{PlanError, Planner, RunOptions};
use crate::robot::Robot;
use crate::task::Task;
use serde::Serialize;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, mpsc};

/// Why the server refused a request or could not run a task.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A request the API answers with a client error: an unknown task or pack, nothing to roll
    /// back to.
    #[error("{0}")]
    Refused(String),

    /// The robot, a task's scene or a pack did not load.
    #[error(transparent)]
    Robot(#[from] crate::robot::LoadError),
    /// A task file is wrong.
    #[error(transparent)]
    Task(#[from] crate::diagnostic::Diagnostic),
    /// The model did not load or answer.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A run could not go on (its trace, its template, its world).
    #[error(transparent)]
    Plan(#[from] crate::planner::PlanError),
    /// The journal of the task a killed server was running could not be taken up.
    #[error(transparent)]
    Resume(#[from] crate::planner::resume::ResumeError),
    /// The worker thread could not start.
    #[error("the serve worker: {0}")]
    Io(#[from] std::io::Error),
}

/// The model the server plans with, with how much of each reply its decoder constrains.
pub struct ServeModel {
    /// The opened `--model` (the oracle is made per task from it, a local model kept warm).
    pub source: Source,
    /// `--constrain`.
    pub constrain: Constrain,
    /// Worked examples per task: the model's profile (a fine-tuned model's is none).
    pub examples: usize,
}

/// How the server keeps and takes tasks.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// What `POST /tasks` accepts.
    pub rules: submit::SubmitRules,
    /// Finished tasks kept in memory (their records, event streams included); the oldest is
    /// dropped past it (docs/reliability.md row 18). `--trace-dir` keeps every trace on disk.
    pub history: usize,
    /// Where each task's trace is written as it runs (`--trace-dir`).
    pub trace_dir: Option<PathBuf>,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self { rules: submit::SubmitRules::default(), history: 100, trace_dir: None }
    }
}

/// Builds the model on the worker thread (a model need not be `Send`).
pub type ModelFactory = Box<dyn FnOnce() -> Result<ServeModel, ModelError> + Send>;

/// The models a task may choose (`--model`, several times), each by its name; the first is the
/// default. A model is built on its first task and kept.
pub type Models = Vec<(String, ModelFactory)>;

/// Where a task is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskState {
    /// Waiting for the robot.
    Queued,
    /// Being planned and carried out.
    Running,
    /// Ended (its summary says how).
    Done,
    /// Could not run (unknown task, setup error, model failure).
    Error,
}

/// One submitted task and everything its run emitted so far.
#[derive(Debug, Clone, Serialize)]
pub struct TaskRecord {
    /// Server-assigned id.
    pub id: u64,
    /// The task as submitted: its shipped name, a name in `--task-dir`, or `<inline> NAME`.
    pub task: String,
    /// World seed.
    pub seed: u64,
    /// The model it is planned with (one the server was started with).
    pub model: String,
    /// Whether each motion waits for `POST /tasks/{id}/approve`.
    pub approve: bool,
    /// Where it is.
    pub state: TaskState,
    /// Where its trace is written (`--trace-dir`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trace_file: Option<String>,
    /// Taken up from the journal a killed server left in `--trace-dir` (its `trace_file`).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub resumed: bool,
    /// The run's summary, once done.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub summary: Option<Value>,
    /// Why it could not run.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The stream: `{"type": "token"|"event"|"end", ...}` objects in order.
    #[serde(skip)]
    pub stream: Vec<Arc<str>>,
}

impl TaskRecord {
    /// The record without its stream (cheap to copy).
    pub fn status(&self) -> TaskRecord {
        TaskRecord {
            id: self.id,
            task: self.task.clone(),
            seed: self.seed,
            model: self.model.clone(),
            approve: self.approve,
            state: self.state,
            trace_file: self.trace_file.clone(),
            resumed: self.resumed,
            summary: self.summary.clone(),
            error: self.error.clone(),
            stream: Vec::new(),
        }
    }

    /// Whether nothing more will be appended.
    pub fn finished(&self) -> bool {
        matches!(self.state, TaskState::Done | TaskState::Error)
    }
}

/// What the API and the worker share.
pub struct Shared {
    /// Robot profile reference.
    pub robot: String,
    /// The robot's packs, every version kept, live-reloaded from disk.
    pub packs: Arc<packs::PackRegistry>,
    tasks: Mutex<BTreeMap<u64, TaskRecord>>,
    changed: tokio::sync::watch::Sender<u64>,
    stop: AtomicBool,
    /// The running task's robot's emergency stop, and whether a motion is running on it now
    /// (its intent written, its outcome not yet).
    estop: Mutex<Option<crate::capability::estop::EStop>>,
    in_motion: AtomicBool,
    next_id: AtomicU64,
    jobs: Mutex<mpsc::Sender<Job>>,
    options: ServeOptions,
    /// The names of the models tasks may choose, the default first.
    models: Vec<String>,
    /// The open approval question of the running task.
    pub approvals: approval::Approvals,
    /// The camera picture of each detection step, by task and step (dropped with the task).
    frames: Mutex<BTreeMap<(u64, usize), Frame>>,
    /// What `/metrics` counts.
    pub counters: Counters,
    /// When the server started (seconds since the epoch): names its trace files apart from an
    /// earlier run's.
    started_unix: u64,
}

/// A queued task, with the journal it continues when it is one a killed server was running.
struct Job {
    id: u64,
    task: Box<Task>,
    journal: Option<Box<crate::planner::resume::Journal>>,
}

/// A camera picture (PNG).
pub type Frame = Arc<[u8]>;

/// Counts since the server started, for `/metrics`.
#[derive(Debug, Default)]
pub struct Counters {
    /// Steps run.
    pub steps: AtomicU64,
    /// Actions refused before anything moved (invalid, unsourced, infeasible, declined).
    pub refusals: AtomicU64,
    /// Time of all steps, microseconds.
    pub step_us: AtomicU64,
}

/// What `POST /tasks` asks for, read and checked.
#[derive(Debug)]
pub struct Submission {
    /// The task.
    pub task: Task,
    /// How the record shows it.
    pub shown: String,
    /// World seed.
    pub seed: u64,
    /// The model's name (`None`: the default).
    pub model: Option<String>,
    /// Ask before each motion.
    pub approve: bool,
}

impl Shared {
    /// The names of the models a task may choose, the default first.
    pub fn models(&self) -> &[String] {
        &self.models
    }

    /// The rules `POST /tasks` reads its task with.
    pub fn rules(&self) -> &submit::SubmitRules {
        &self.options.rules
    }

    /// The camera picture of task `id`'s detection at `step`.
    pub fn frame(&self, id: u64, step: usize) -> Option<Frame> {
        self.frames.lock().unwrap().get(&(id, step)).cloned()
    }

    /// Tasks waiting for the robot.
    pub fn queued(&self) -> usize {
        self.tasks.lock().unwrap().values().filter(|t| t.state == TaskState::Queued).count()
    }

    /// The function list the model sees now.
    pub fn tools(&self) -> Vec<Value> {
        self.packs.current().1.iter().flat_map(|p| p.schemas.values().map(|s| s.as_tool())).collect()
    }

    /// A snapshot of task `id`.
    pub fn task(&self, id: u64) -> Option<TaskRecord> {
        self.tasks.lock().unwrap().get(&id).cloned()
    }

    /// Task `id` without its stream.
    pub fn task_status(&self, id: u64) -> Option<TaskRecord> {
        self.tasks.lock().unwrap().get(&id).map(TaskRecord::status)
    }

    /// Every task, without their streams.
    pub fn tasks(&self) -> Vec<TaskRecord> {
        self.tasks.lock().unwrap().values().map(TaskRecord::status).collect()
    }

    /// Stream item `index` of task `id`, or whether the stream has ended.
    pub fn item(&self, id: u64, index: usize) -> Item {
        let tasks = self.tasks.lock().unwrap();
        match tasks.get(&id) {
            None => Item::Gone,
            Some(t) if index < t.stream.len() => Item::Line(t.stream[index].clone()),
            Some(t) if t.finished() => Item::Gone,
            Some(_) => Item::Pending,
        }
    }

    /// Wakes when any task changes.
    pub fn subscribe(&self) -> tokio::sync::watch::Receiver<u64> {
        self.changed.subscribe()
    }

    /// Queue `submission` (its model one the server has); returns its id.
    pub fn submit(&self, submission: Submission) -> Result<u64, ServeError> {
        self.queue(submission, None)
    }

    /// Queue a submission, or (with its journal) a task to take up again.
    fn queue(
        &self,
        submission: Submission,
        journal: Option<Box<crate::planner::resume::Journal>>,
    ) -> Result<u64, ServeError> {
        let Submission { task, shown, seed, model, approve } = submission;
        let model = match model {
            None => self.models[0].clone(),
            Some(name) if self.models.contains(&name) => name,
            Some(name) => {
                return Err(ServeError::Refused(format!(
                    "model '{name}' is not one this server was started with ({})",
                    self.models.join(", ")
                )));
            }
        };
        let mut tasks = self.tasks.lock().unwrap();
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let trace_file = match &journal {
            Some(journal) => Some(journal.path.clone()),
            None => self
                .options
                .trace_dir
                .as_ref()
                .map(|dir| dir.join(format!("serve-{}-task-{id}.jsonl", self.started_unix)).display().to_string()),
        };
        let record = TaskRecord {
            id,
            task: shown,
            seed,
            model,
            approve,
            state: TaskState::Queued,
            trace_file,
            resumed: journal.is_some(),
            summary: None,
            error: None,
            stream: Vec::new(),
        };
        tasks.insert(id, record);
        drop(tasks);
        self.jobs
            .lock()
            .unwrap()
            .send(Job { id, task: Box::new(task), journal })
            .map_err(|_| ServeError::Refused("the worker has stopped".into()))?;
        self.bump();
        Ok(id)
    }

    /// Update task `id` for the last time and, under the same lock, drop the oldest finished
    /// records past the history bound: a client that saw a task end sees the bound kept.
    fn finish(&self, id: u64, f: impl FnOnce(&mut TaskRecord)) {
        let mut tasks = self.tasks.lock().unwrap();
        if let Some(t) = tasks.get_mut(&id) {
            f(t);
        }
        let finished: Vec<u64> = tasks.values().filter(|t| t.finished()).map(|t| t.id).collect();
        let dropped: Vec<u64> =
            finished.iter().take(finished.len().saturating_sub(self.options.history)).copied().collect();
        for id in &dropped {
            tasks.remove(id);
        }
        if !dropped.is_empty() {
            self.frames.lock().unwrap().retain(|(task, _), _| !dropped.contains(task));
        }
        drop(tasks);
        self.bump();
    }

    /// Ask the running task to stop: a motion running now is cut off at once (the emergency
    /// stop: the arm holds where it is), otherwise the run ends after its step and the arm goes
    /// home; queued tasks are cancelled. Returns how many tasks it touched.
    pub fn stop(&self) -> usize {
        self.stop_tasks(self.in_motion.load(Ordering::SeqCst))
    }

    /// The emergency stop: the running task's skill is cut off now, the arm holds where it is
    /// (no homing), queued tasks are cancelled. Returns how many tasks it touched.
    pub fn estop(&self) -> usize {
        self.stop_tasks(true)
    }

    fn stop_tasks(&self, press: bool) -> usize {
        if press && let Some(estop) = self.estop.lock().unwrap().as_ref() {
            estop.press();
        }
        let mut touched = 0;
        let mut tasks = self.tasks.lock().unwrap();
        for t in tasks.values_mut() {
            match t.state {
                TaskState::Running => {
                    self.stop.store(true, Ordering::Release);
                    touched += 1;
                }
                TaskState::Queued => {
                    let error = "cancelled by a stop request";
                    t.state = TaskState::Error;
                    t.error = Some(error.into());
                    t.stream.push(json!({"type": "end", "error": error}).to_string().into());
                    touched += 1;
                }
                _ => {}
            }
        }
        drop(tasks);
        self.bump();
        touched
    }

    /// Move a queued task to running (clearing any earlier stop request) in one step under the
    /// lock, so a stop cannot land between the check and the start; `None` when it is no longer
    /// queued (cancelled).
    fn try_start(&self, id: u64) -> Option<TaskRecord> {
        let mut tasks = self.tasks.lock().unwrap();
        let task = tasks.get_mut(&id).filter(|t| t.state == TaskState::Queued)?;
        task.state = TaskState::Running;
        self.stop.store(false, Ordering::Release);
        let started = task.status();
        drop(tasks);
        self.bump();
        Some(started)
    }

    fn update(&self, id: u64, f: impl FnOnce(&mut TaskRecord)) {
        if let Some(t) = self.tasks.lock().unwrap().get_mut(&id) {
            f(t);
        }
        self.bump();
    }

    /// Whether the running task was asked to stop.
    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }

    /// Keep the camera picture of task `id`'s detection at `step`.
    fn keep_frame(&self, id: u64, step: usize, png: Frame) {
        self.frames.lock().unwrap().insert((id, step), png);
    }

    fn push(&self, id: u64, item: Value) {
        let line: Arc<str> = item.to_string().into();
        self.update(id, |t| t.stream.push(line));
    }

    fn bump(&self) {
        self.changed.send_modify(|n| *n += 1);
    }
}

/// One step of a stream.
#[derive(Debug)]
pub enum Item {
    /// The next line.
    Line(Arc<str>),
    /// Not yet there: wait for a change.
    Pending,
    /// The stream has ended (or there is no such task).
    Gone,
}

/// Start the worker for `robot`; each model is built on its thread by its factory, on the first
/// task that chooses it.
pub fn start(robot: &str, models: Models, options: ServeOptions) -> Result<Arc<Shared>, ServeError> {
    if models.is_empty() {
        return Err(ServeError::Refused("give at least one --model".into()));
    }
    if let Some(dir) = &options.trace_dir {
        std::fs::create_dir_all(dir)?;
    }
    let location = crate::robot::resolve_robot(robot)?;
    let registry = Arc::new(packs::PackRegistry::load(&location)?);
    registry.watch(std::time::Duration::from_millis(250));
    let profile = registry.profile();
    let lock = crate::robot::control::ControlLock::open(&profile.name, profile.backend != "sim")?;
    let (jobs, queue) = mpsc::channel();
    let shared = Arc::new(Shared {
        robot: robot.to_string(),
        packs: registry,
        tasks: Mutex::default(),
        changed: tokio::sync::watch::channel(0).0,
        stop: AtomicBool::new(false),
        estop: Mutex::new(None),
        in_motion: AtomicBool::new(false),
        next_id: AtomicU64::new(1),
        jobs: Mutex::new(jobs),
        options,
        models: models.iter().map(|(name, _)| name.clone()).collect(),
        approvals: approval::Approvals::default(),
        frames: Mutex::default(),
        counters: Counters::default(),
        started_unix: std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs()),
    });
    let worker = shared.clone();
    std::thread::Builder::new()
        .name("lightplanner-serve".into())
        .spawn(move || work(&worker, models, &queue, &lock))?;
    shared.resume_unfinished();
    Ok(shared)
}

/// A model of the server: its factory until a task chose it, then what the factory built.
enum Slot {
    Waiting(Option<ModelFactory>),
    Built(Box<Result<ServeModel, String>>),
}

fn work(shared: &Shared, models: Models, queue: &mpsc::Receiver<Job>, lock: &crate::robot::control::ControlLock) {
    let mut slots: Vec<(String, Slot)> =
        models.into_iter().map(|(name, factory)| (name, Slot::Waiting(Some(factory)))).collect();
    for Job { id, task, journal } in queue {
        let Some(record) = shared.try_start(id) else {
            shared.finish(id, |_| {});
            continue;
        };
        let (_, slot) = slots.iter_mut().find(|(name, _)| *name == record.model).expect("submit checked the model");
        if let Slot::Waiting(factory) = slot {
            let factory = factory.take().expect("a waiting slot holds its factory");
            *slot = Slot::Built(Box::new(factory().map_err(|e| e.to_string())));
        }
        let Slot::Built(model) = slot else { unreachable!("the slot was just built") };
        // The robot is this task's until it ends: an MCP motion call waits or is refused.
        let held = lock.hold();
        let result = match (model.as_mut(), held) {
            (_, Err(e)) => Err(ServeError::Refused(format!("the robot's control lock: {e}"))),
            (Ok(model), Ok(_held)) => run_one(shared, model, &record, &task, journal),
            (Err(e), Ok(_)) => Err(ServeError::Refused(format!("the model did not load: {e}"))),
        };
        match result {
            Ok(summary) => {
                shared.push(id, json!({"type": "end", "summary": summary}));
                shared.finish(id, |t| {
                    t.summary = Some(summary);
                    t.state = TaskState::Done;
                });
            }
            Err(e) => {
                let error = e.to_string();
                shared.push(id, json!({"type": "end", "error": error}));
                shared.finish(id, |t| {
                    t.error = Some(error);
                    t.state = TaskState::Error;
                });
            }
        }
    }
}

fn run_one(
    shared: &Shared,
    model: &mut ServeModel,
    record: &TaskRecord,
    task: &Task,
    journal: Option<Box<crate::planner::resume::Journal>>,
) -> Result<Value, ServeError> {
    let registry = &shared.packs;
    let backend = crate::capability::sim::SimBackend::new(&task.scene, record.seed)
        .map_err(|e| crate::diagnostic::Diagnostic::file(&task.scene_location, e.to_string()))?;
    let (generation, packs) = registry.current();
    let robot = Robot::with_packs(registry.profile(), registry.location.clone(), packs, Box::new(backend));
    *shared.estop.lock().unwrap() = Some(robot.estop());
    shared.in_motion.store(false, Ordering::SeqCst);
    let mut recorder = recorder::Recorder::new(shared, record.id, &robot, generation);
    let mut options = RunOptions::defaults(task, model.source.template().clone(), record.seed, &shared.robot);
    options.approve = record.approve;
    options.constrain = model.constrain;
    options.examples = model.examples;
    let mut planner_model = model.source.for_task(task, &robot)?;
    let summary = match journal {
        Some(journal) => {
            // The killed server's task: its steps rebuilt on this fresh world, the journal
            // continued (planner/resume.rs).
            let setup = journal.setup()?;
            options.max_steps = setup.max_steps;
            options.memory = setup.memory;
            options.derived = setup.derived;
            robot.check_feasibility(options.feasible_only);
            let rebuilt = crate::planner::resume::rebuild(&robot, &journal, options.memory, options.derived, true)?;
            let journal = *journal;
            Planner::new(&robot, task, options, Some(journal.writer)).resume(
                rebuilt,
                planner_model.as_mut(),
                &mut recorder,
            )
        }
        None => {
            let trace = match &record.trace_file {
                Some(path) => {
                    Some(crate::trace::TraceWriter::create(std::path::Path::new(path)).map_err(PlanError::from)?)
                }
                None => None,
            };
            Planner::new(&robot, task, options, trace).run(planner_model.as_mut(), &mut recorder)
        }
    };
    *shared.estop.lock().unwrap() = None;
    shared.in_motion.store(false, Ordering::SeqCst);
    let summary = summary?;
    // Where the run left the arm (a stopped run sends it home), as the simulator knows it.
    if let Ok(world) = robot.world_state() {
        let home = lightplanner_sim::HOME;
        let at_home = [world.arm.x - home.x, world.arm.y - home.y, world.arm.z - home.z].iter().all(|d| d.abs() < 1e-3);
        shared.push(record.id, json!({"type": "arm", "pose": world.arm, "home": at_home, "held": world.held}));
    }
    Ok(serde_json::to_value(summary).expect("a summary serializes"))
}
