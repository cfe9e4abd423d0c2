//! A robot: its profile (parsed once), its loaded packs and its backend, and the path of one
//! skill call — schema validation first, then a fresh sandboxed instance under fuel, an epoch
//! deadline and a memory cap, then the host's verdict on what came back.
//!
//! Everything a robot is built from is opened here: [`Robot::open`] resolves a profile by name
//! or path, parses it, makes the backend it asks for ([`backend`]: the profile's, a given scene,
//! or one the caller made) and loads its packs.

pub mod backend;
pub mod control;
pub mod feasible;
pub mod profile;

use crate::annotation::{Annotated, KindMap, Role};
use crate::capability::Capability;
use crate::capability::backend::{Backend, BackendWorker, WorkerError};
use crate::capability::sim::SimBackend;
use crate::catalog::{self, Location};
use crate::diagnostic::{Diagnostic, Diagnostics};
use crate::outcome::{Cause, Outcome, Status};
use crate::pack::{self, Grant, LoadedPack};
use crate::runtime::guest::RawOutcome;
use crate::runtime::host::{Capabilities, HostState};
use crate::runtime::{Limits, engine};
use feasible::{Feasibility, Tracked, box_of};
use lightplanner_sim::SceneState;
use profile::RobotProfile;
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;
use wasmtime::{Store, Trap};

pub use backend::Backing;

/// Why a robot could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// No profile by that name or path.
    #[error("unknown robot '{0}': not a built-in profile ({1}) and not a file")]
    UnknownRobot(String, String),
    /// The profile, its backend's world or one of its packs has problems: every one of them.
    #[error(transparent)]
    Invalid(#[from] Diagnostics),
}

impl From<Diagnostic> for LoadError {
    fn from(d: Diagnostic) -> Self {
        LoadError::Invalid(d.into())
    }
}

/// Why the simulated world behind a robot could not be read.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// The backend is not the simulator (a mock, a real robot).
    #[error("the robot's backend is not the simulator")]
    NotSimulated,
    /// The backend thread did not answer.
    #[error("reading the world: {0}")]
    Backend(#[from] WorkerError),
}

/// A call the robot cannot even attempt.
#[derive(Debug, thiserror::Error)]
#[error("robot '{robot}' has no skill named '{skill}' (it has: {known})")]
pub struct UnknownSkill {
    /// The requested skill.
    pub skill: String,
    /// The robot.
    pub robot: String,
    /// The skills it has.
    pub known: String,
}

/// A loaded robot, ready to take skill calls.
pub struct Robot {
    /// Its profile.
    pub profile: RobotProfile,
    /// Where the profile came from.
    pub location: Location,
    /// Its packs, swapped as a whole ([`Robot::swap_packs`]): a call holds the set it started
    /// with, so it finishes on the versions it began on.
    packs: RwLock<Arc<PackSet>>,
    caps: Arc<Capabilities>,
    /// What the host tracks between calls for the feasibility check.
    tracked: Mutex<Tracked>,
    /// Whether calls are checked for feasibility (off only for the `feasibility` ablation).
    checked: std::sync::atomic::AtomicBool,
}

/// The packs of a robot at one moment, with the skill -> pack index.
#[derive(Debug, Clone)]
pub struct PackSet {
    /// The packs, in profile order.
    pub packs: Vec<Arc<LoadedPack>>,
    skills: BTreeMap<String, usize>,
}

impl PackSet {
    /// The set of `packs` (in profile order).
    pub fn new(packs: Vec<Arc<LoadedPack>>) -> Self {
        let mut skills = BTreeMap::new();
        for (index, pack) in packs.iter().enumerate() {
            for skill in pack.schemas.keys() {
                skills.insert(skill.clone(), index);
            }
        }
        Self { packs, skills }
    }

    /// The pack serving `skill`.
    pub fn pack_of(&self, skill: &str) -> Option<&Arc<LoadedPack>> {
        self.skills.get(skill).map(|&i| &self.packs[i])
    }
}

/// Resolve a robot reference (built-in name or path) to its profile file.
pub fn resolve_robot(reference: &str) -> Result<Location, LoadError> {
    catalog::robot(reference)
        .ok_or_else(|| LoadError::UnknownRobot(reference.to_string(), catalog::builtin_robots().join(", ")))
}

/// Inspect a profile and all its packs, collecting every problem (what `check` reports).
pub fn inspect_robot(location: &Location) -> (Option<(RobotProfile, Vec<LoadedPack>)>, Vec<Diagnostic>) {
    let profile = match RobotProfile::load(location) {
        Ok(p) => p,
        Err(e) => return (None, vec![e]),
    };
    match inspect_packs(&profile, location) {
        (Some(packs), problems) => (Some((profile, packs)), problems),
        (None, problems) => (None, problems),
    }
}

/// Inspect the packs of an already parsed `profile` (found at `location`), collecting every
/// problem; the packs only when there is none.
pub fn inspect_packs(profile: &RobotProfile, location: &Location) -> (Option<Vec<LoadedPack>>, Vec<Diagnostic>) {
    let granted: BTreeSet<Capability> = profile.grants.iter().copied().collect();
    let linker = match crate::runtime::linker(&granted) {
        Ok(l) => l,
        Err(e) => return (None, vec![Diagnostic::new(location, "grants", crate::runtime::root_message(&e))]),
    };
    let grant = Grant { granted: &granted, profile: &profile.name, linker: &linker };
    let mut problems = Vec::new();
    let mut packs: Vec<LoadedPack> = Vec::new();
    for reference in &profile.packs {
        let Some(pack_location) = catalog::pack(reference, location) else {
            problems.push(Diagnostic::new(
                location,
                "packs",
                format!("unknown pack '{reference}': not built in and not a path"),
            ));
            continue;
        };
        let (loaded, mut found) = pack::inspect(&pack_location, &grant);
        problems.append(&mut found);
        if let Some(loaded) = loaded {
            for skill in loaded.schemas.keys() {
                if let Some(other) = packs.iter().find(|p| p.schemas.contains_key(skill)) {
                    problems.push(Diagnostic::new(
                        location,
                        "packs",
                        format!("skill '{skill}' is in both '{}' and '{}'", other.manifest.name, loaded.manifest.name),
                    ));
                }
            }
            packs.push(loaded);
        }
    }
    let finishing: Vec<String> = packs
        .iter()
        .flat_map(|p| p.manifest.annotations().filter(|(_, a)| a.role == Role::Finish).map(|(n, _)| n.to_string()))
        .collect();
    if finishing.len() > 1 {
        problems.push(Diagnostic::new(
            location,
            "packs",
            format!(
                "more than one skill has role finish ({}): a planner would not know which ends the task",
                finishing.join(", ")
            ),
        ));
    }
    if problems.is_empty() { (Some(packs), problems) } else { (None, problems) }
}

impl Robot {
    /// Open the robot `reference` (a built-in profile name or a path): the profile is parsed
    /// once, its backend made as `backing` says, its packs loaded.
    pub fn open(reference: &str, backing: Backing<'_>) -> Result<Robot, LoadError> {
        let location = resolve_robot(reference)?;
        let profile = RobotProfile::load(&location)?;
        let backend = backing.backend(&profile, &location)?;
        Self::assemble(profile, location, backend)
    }

    /// Load the robot whose profile is at `location`, serving its capabilities with `backend`.
    pub fn load(location: &Location, backend: Box<dyn Backend>) -> Result<Robot, LoadError> {
        Self::assemble(RobotProfile::load(location)?, location.clone(), backend)
    }

    fn assemble(profile: RobotProfile, location: Location, backend: Box<dyn Backend>) -> Result<Robot, LoadError> {
        let (packs, problems) = inspect_packs(&profile, &location);
        let Some(packs) = packs else { return Err(LoadError::Invalid(Diagnostics(problems))) };
        let packs = packs.into_iter().map(Arc::new).collect();
        Ok(Self::with_packs(profile, location, packs, backend))
    }

    /// A robot of `profile` over `backend` with packs already loaded (by `serve`, which keeps
    /// the current versions across tasks).
    pub fn with_packs(
        profile: RobotProfile,
        location: Location,
        packs: Vec<Arc<LoadedPack>>,
        backend: Box<dyn Backend>,
    ) -> Robot {
        let worker = BackendWorker::spawn(backend, Duration::from_millis(profile.limits.backend_timeout_ms));
        let estop = crate::capability::estop::EStop::new(worker.stopper());
        let caps = Arc::new(Capabilities { worker, envelope: profile.safety, estop });
        Robot {
            profile,
            location,
            packs: RwLock::new(Arc::new(PackSet::new(packs))),
            caps,
            tracked: Mutex::new(Tracked::default()),
            checked: std::sync::atomic::AtomicBool::new(true),
        }
    }

    /// The robot's emergency stop ([`crate::capability::estop`]), to hand to whoever may press it.
    pub fn estop(&self) -> crate::capability::estop::EStop {
        self.caps.estop.clone()
    }

    /// The packs now.
    pub fn pack_set(&self) -> Arc<PackSet> {
        self.packs.read().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Replace the packs at once. A call already running keeps the set it started with.
    pub fn swap_packs(&self, packs: Vec<Arc<LoadedPack>>) {
        *self.packs.write().unwrap_or_else(|e| e.into_inner()) = Arc::new(PackSet::new(packs));
    }

    /// The function list the LLM sees, in the OpenAI tools format, in pack then manifest order.
    pub fn tools(&self) -> Vec<Value> {
        self.pack_set().packs.iter().flat_map(|p| p.schemas.values().map(|s| s.as_tool())).collect()
    }

    /// The role `skill` declares in its pack ([`Role::Motion`] for an unknown skill).
    pub fn role(&self, skill: &str) -> Role {
        self.pack_of(skill).map_or(Role::default(), |p| p.manifest.skills[skill].annotations.role)
    }

    /// Every skill's annotations, as the packs declare them.
    pub fn annotated(&self) -> Annotated {
        let set = self.pack_set();
        Annotated(
            set.packs.iter().flat_map(|p| p.manifest.annotations().map(|(n, a)| (n.to_string(), a.clone()))).collect(),
        )
    }

    /// The names of every skill.
    pub fn skill_names(&self) -> Vec<String> {
        self.pack_set().skills.keys().cloned().collect()
    }

    /// The pack serving `skill`.
    pub fn pack_of(&self, skill: &str) -> Option<Arc<LoadedPack>> {
        self.pack_set().pack_of(skill).cloned()
    }

    /// The schema violations of `args` for `skill`; `None` for an unknown skill.
    pub fn validate(&self, skill: &str, args: &Value) -> Option<Vec<crate::outcome::Violation>> {
        self.pack_of(skill).map(|p| p.schemas[skill].validate(args))
    }

    /// The arguments of `skill` that must be copied from a detection (empty for an unknown
    /// skill).
    pub fn detection_sources(&self, skill: &str) -> Vec<crate::schema::DetectionSource> {
        self.pack_of(skill).map(|p| p.schemas[skill].detection_sources().to_vec()).unwrap_or_default()
    }

    /// What the host knows now for the feasibility check: the annotations, the kind map, the
    /// gripper (asked of the arm) and what earlier calls left.
    pub fn feasibility(&self) -> Feasibility {
        let holding = self.gripper_holding();
        Feasibility {
            annotated: self.annotated(),
            kinds: self.kinds().clone(),
            holding,
            tracked: self.tracked.lock().unwrap_or_else(|e| e.into_inner()).clone(),
        }
    }

    /// Whether the gripper holds something, as the arm reports it (`None`: no arm, or it did
    /// not answer): one backend query, without the rest of [`Robot::feasibility`].
    pub fn gripper_holding(&self) -> Option<bool> {
        self.caps.worker.call(|b| b.gripper()).ok().and_then(Result::ok).map(|g| g.holding)
    }

    /// Check calls for feasibility (the default), or not (the `feasibility` ablation: what a
    /// robot without the check would run).
    pub fn check_feasibility(&self, on: bool) {
        self.checked.store(on, std::sync::atomic::Ordering::Relaxed);
    }

    /// The profile's label words -> kinds.
    pub fn kinds(&self) -> &KindMap {
        &self.profile.kinds
    }

    /// The simulator's current state behind this robot.
    pub fn world_state(&self) -> Result<SceneState, WorldError> {
        self.with_backend(|b| b.as_any_mut().downcast_mut::<SimBackend>().map(|s| s.world.state()))?
            .ok_or(WorldError::NotSimulated)
    }

    /// Run something on the backend's thread (inspect the simulator's state, say).
    pub fn with_backend<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut dyn Backend) -> R + Send + 'static,
    ) -> Result<R, WorkerError> {
        self.caps.worker.call(f)
    }

    /// Call `skill` with `args`. Invalid arguments are refused before any WASM runs; faults in
    /// the skill become failed outcomes with a cause token; the host lives on.
    pub fn call(&self, skill: &str, args: &Value) -> Result<Outcome, UnknownSkill> {
        let pack = self.pack_of(skill).ok_or_else(|| UnknownSkill {
            skill: skill.to_string(),
            robot: self.profile.name.clone(),
            known: self.skill_names().join(", "),
        })?;
        let _span = tracing::info_span!("skill_call", skill, pack = %pack.manifest.name).entered();
        let schema = &pack.schemas[skill];
        let mut violations = schema.validate(args);
        if violations.is_empty() {
            violations = self.box_violations(args, schema.detection_sources());
        }
        if !violations.is_empty() {
            return Ok(Outcome::invalid_args(skill, violations));
        }
        if self.caps.estop.is_pressed() {
            let why = "The emergency stop is pressed: nothing runs until it is released.";
            return Ok(Outcome::host_failure(skill, Cause::Interrupted, why));
        }
        let feasibility = self.feasibility();
        if self.checked.load(std::sync::atomic::Ordering::Relaxed)
            && let Err(why) = feasibility.check_call(skill, args, schema.detection_sources())
        {
            return Ok(Outcome::host_failure(skill, Cause::Infeasible, why));
        }
        let outcome = self.run_sandboxed(&pack, skill, &args.to_string());
        if outcome.cause.is_some_and(Cause::halts_arm) {
            self.caps.worker.halt();
        }
        if outcome.is_success() {
            let source = schema.detection_sources().first();
            let label = source.and_then(|s| box_of(args, &s.field)).and_then(|b| feasibility.label_of(&b));
            let label = label.map(str::to_string);
            let holding = self.caps.worker.call(|b| b.gripper()).ok().and_then(Result::ok).map(|g| g.holding);
            let annotations = &pack.manifest.skills[skill].annotations;
            let mut tracked = self.tracked.lock().unwrap_or_else(|e| e.into_inner());
            tracked.record(Some(annotations), args, outcome.result.as_ref(), label.as_deref(), holding);
        }
        Ok(outcome)
    }

    /// What JSON Schema cannot say about a box: `x0 < x1`, `y0 < y1`, inside the camera image,
    /// and no more than half of it (no object the arm acts on fills half the view; a box that
    /// does would only grab whatever is nearest its centre).
    fn box_violations(
        &self,
        args: &Value,
        sources: &[crate::schema::DetectionSource],
    ) -> Vec<crate::outcome::Violation> {
        let camera = self.caps.worker.call(|b| b.camera()).ok();
        let (width, height) =
            camera.map_or((f64::INFINITY, f64::INFINITY), |c| (f64::from(c.width), f64::from(c.height)));
        let mut out = Vec::new();
        for source in sources {
            let Some([x0, y0, x1, y1]) = box_of(args, &source.field) else { continue };
            let why = if x0 >= x1 || y0 >= y1 {
                Some(format!("[{x0}, {y0}, {x1}, {y1}] is not a box: x0 < x1 and y0 < y1 are needed"))
            } else if x0 < 0.0 || y0 < 0.0 || x1 > width || y1 > height {
                Some(format!("[{x0}, {y0}, {x1}, {y1}] leaves the {width}x{height} image"))
            } else if (x1 - x0) * (y1 - y0) > 0.5 * width * height {
                Some(format!("[{x0}, {y0}, {x1}, {y1}] covers more than half of the image: it is no object's box"))
            } else {
                None
            };
            if let Some(reason) = why {
                out.push(crate::outcome::Violation { pointer: format!("/{}", source.field), reason });
            }
        }
        out
    }

    fn run_sandboxed(&self, pack: &LoadedPack, skill: &str, args: &str) -> Outcome {
        let limits = self.profile.limits;
        let mut store = Store::new(engine(), HostState::new(self.caps.clone(), (limits.memory_mib as usize) << 20));
        store.limiter(|s| &mut s.memory);
        store.set_hostcall_fuel(limits.max_output_bytes.max(1 << 16));
        if let Err(e) = store.set_fuel(limits.fuel) {
            return Outcome::host_failure(skill, Cause::Trap, format!("could not set the fuel budget: {e}"));
        }
        // Every tick the call is looked at: cut off when the emergency stop is pressed, when
        // its deadline has passed (both trap as an interrupt; `classify` tells them apart).
        let deadline = std::time::Instant::now() + Duration::from_millis(limits.timeout_ms);
        let estop = self.caps.estop.clone();
        store.epoch_deadline_callback(move |_| {
            if estop.is_pressed() || std::time::Instant::now() >= deadline {
                Ok(wasmtime::UpdateDeadline::Interrupt)
            } else {
                Ok(wasmtime::UpdateDeadline::Continue(1))
            }
        });
        store.set_epoch_deadline(1);
        let result = pack.invoke(&mut store, skill, args);
        let state = store.data();
        match result {
            Ok(raw) => self.verdict(skill, raw, state, &limits),
            Err(err) => {
                let (cause, what) = classify(&err, state, &limits);
                tracing::warn!(cause = cause.token(), error = %format!("{err:#}"), "skill call contained");
                Outcome::host_failure(skill, cause, format!("The skill {skill} was stopped: {what}."))
            }
        }
    }

    /// The host's verdict on a skill that returned: faults it recorded win over what the
    /// skill says; the result must be JSON and within the output limit.
    fn verdict(&self, skill: &str, raw: RawOutcome, state: &HostState, limits: &Limits) -> Outcome {
        let size = raw.result.as_ref().map_or(0, String::len) + raw.feedback.as_ref().map_or(0, String::len);
        if size > limits.max_output_bytes {
            return Outcome::host_failure(
                skill,
                Cause::InvalidOutput,
                format!(
                    "The skill {skill} returned {size} bytes; the limit is {}. The output was discarded.",
                    limits.max_output_bytes
                ),
            );
        }
        let result = match raw.result.as_deref().map(serde_json::from_str::<Value>) {
            None => None,
            Some(Ok(value)) => Some(value),
            Some(Err(e)) => {
                return Outcome::host_failure(
                    skill,
                    Cause::InvalidOutput,
                    format!("The skill {skill} returned a result that is not JSON ({e}). The output was discarded."),
                );
            }
        };
        let status = if raw.success { Status::Success } else { Status::Failed };
        let mut outcome = Outcome {
            skill: skill.to_string(),
            status,
            result,
            feedback: raw.feedback,
            cause: None,
            violations: Vec::new(),
        };
        // A denial or backend fault fails the call even when the skill carried on or hid it.
        if let Some(fault) = state.faults.iter().find(|f| f.cause != Cause::Denied).or(state.faults.first()) {
            outcome.status = Status::Failed;
            outcome.cause = Some(fault.cause);
            if outcome.feedback.is_none() || fault.cause != Cause::Denied {
                outcome.feedback = Some(merge_feedback(outcome.feedback.take(), &fault.message));
            }
        }
        outcome
    }
}

fn merge_feedback(skill_said: Option<String>, host_says: &str) -> String {
    match skill_said {
        Some(text) if text.contains(host_says) => text,
        Some(text) => format!("{text} ({host_says})"),
        None => host_says.to_string(),
    }
}

/// Which limit or fault stopped a call that did not return.
fn classify(err: &wasmtime::Error, state: &HostState, limits: &Limits) -> (Cause, String) {
    if state.estopped() {
        return (Cause::Interrupted, "the emergency stop cut it off; the arm holds where it stopped".into());
    }
    if state.memory.hit {
        return (Cause::Oom, format!("it tried to grow its memory past the {} MiB cap", limits.memory_mib));
    }
    match err.downcast_ref::<Trap>() {
        Some(Trap::OutOfFuel) => (Cause::Fuel, format!("it spent its fuel budget of {} units", limits.fuel)),
        Some(Trap::Interrupt) => (Cause::Timeout, format!("it ran past its {} ms deadline", limits.timeout_ms)),
        Some(trap) => (Cause::Trap, format!("it trapped ({trap})")),
        None => {
            // wasmtime's hostcall-fuel error type is private; its message is stable.
            if format!("{err:#}").contains("fuel allocated for hostcalls") {
                return (
                    Cause::InvalidOutput,
                    format!(
                        "it passed more than {} bytes across the sandbox boundary",
                        limits.max_output_bytes.max(1 << 16)
                    ),
                );
            }
            if let Some(fault) = state.faults.iter().find(|f| f.cause == Cause::Timeout) {
                return (Cause::Timeout, fault.message.clone());
            }
            (Cause::Trap, format!("it failed in the host interface ({})", crate::runtime::root_message(err)))
        }
    }
}
