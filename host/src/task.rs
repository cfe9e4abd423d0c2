//! Task files (`tasks/*.json`, schema `schemas/task.schema.json`): an instruction for the
//! planner, the scene it runs in, goal predicates over the final state and a reference plan
//! written against scene object ids. Shipped tasks are embedded in the binary and found by
//! name from any directory; a path always overrides.

use crate::annotation::{Annotated, Role};
use crate::capability::sim;
use crate::catalog::{self, Location};
use crate::diagnostic::Diagnostic;
use crate::goal::Predicate;
use crate::robot::profile::RobotProfile;
use crate::robot::{Backing, LoadError, Robot};
use lightplanner_sim::perception;
use lightplanner_sim::{Category, Scene};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The robot a task runs on unless it names another.
pub const DEFAULT_ROBOT: &str = "ur3-tabletop";
/// The skill that puts the held object somewhere (its plan steps also name what is `holding`).
pub const PUT: &str = "put";
/// The mobile skill that drives to a named site (plan steps name the `site`).
pub const NAVIGATE: &str = "navigation";
/// The face skill (plan steps name the face `id`); it returns the person's box.
pub const FACES: &str = "faceRecognition";

/// How much reasoning a task asks of the planner (the paper's two task subsets).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TaskCategory {
    /// Simple semantic mapping: the instruction names the objects.
    Simple,
    /// Dynamic semantic reasoning: the planner must work out which object is meant
    /// (largest, leftmost, the one on top, ...) from the detections.
    Dynamic,
}

/// The paper's horizon classes by action-chain length.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HorizonClass {
    /// 2-4 actions.
    Short,
    /// 5-6 actions.
    Medium,
    /// 7 actions or more.
    Long,
}

impl HorizonClass {
    /// The class of an action chain of `length` actions.
    pub fn of(length: usize) -> HorizonClass {
        match length {
            0..=4 => HorizonClass::Short,
            5..=6 => HorizonClass::Medium,
            _ => HorizonClass::Long,
        }
    }
}

/// One step of a reference plan. A detection step names its query (`object`); an action step
/// names its `target` object id, and the box is resolved at run time from the detections; a
/// `put` also names the id it is `holding`; `taskFinish` names nothing.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanStep {
    /// The skill to call.
    pub skill: String,
    /// Detection only: the query, e.g. "block".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object: Option<String>,
    /// Action only: the scene id of the object acted on (for `put`: where it goes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<String>,
    /// `put` only: the scene id of the held object.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub holding: Option<String>,
    /// Action only: the detection label whose box to use, when it is not the target's name
    /// (default: the name, or "<name> handle" for `open`/`close` on a drawer).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// `navigation` only: the site to drive to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub site: Option<String>,
    /// `faceRecognition` only: the face id to find.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    /// The role the skill declares in the robot's packs (filled in when the task is loaded).
    #[serde(skip)]
    pub role: Role,
}

impl PlanStep {
    /// Whether this step is a detection (its skill declares the role: 2dDetection, search).
    pub fn is_detection(&self) -> bool {
        self.role == Role::Detection
    }

    /// Whether this step returns boxes that show `object` (`handle`: its drawer handle).
    pub fn sees(&self, object: &lightplanner_sim::ObjectSpec, handle: bool) -> bool {
        call_sees(&self.skill, self.role, self.object.as_deref(), self.id.as_deref(), object, handle)
    }

    /// Whether this step counts toward the action-chain length (everything but the finish).
    pub fn counts(&self) -> bool {
        self.role.counts()
    }
}

/// A task file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// Editor hint; ignored.
    #[serde(rename = "$schema", default, skip_serializing_if = "Option::is_none")]
    pub schema: Option<String>,
    /// Task name: the file stem.
    pub name: String,
    /// What the planner is told to do.
    pub instruction: String,
    /// A built-in scene name, or a path relative to the task file.
    pub scene: String,
    /// Simple mapping or dynamic reasoning.
    pub category: TaskCategory,
    /// The most steps a planner may take before the trial counts as failed.
    pub horizon: usize,
    /// Free text for people.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// The robot profile the task is written for (default `ur3-tabletop`); `run` uses it
    /// unless `--robot` says otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<String>,
    /// What must hold in the final state.
    pub goal: Vec<Predicate>,
    /// A plan that achieves the goal.
    pub plan: Vec<PlanStep>,
}

/// A task, loaded and checked against its scene.
#[derive(Debug, Clone)]
pub struct Task {
    /// The file as written.
    pub spec: TaskSpec,
    /// Where it came from.
    pub location: Location,
    /// Its scene.
    pub scene: Scene,
    /// Where the scene came from.
    pub scene_location: Location,
    /// The annotations of the skills of the robot the task is written for (what its plan's
    /// roles come from).
    pub skills: Annotated,
}

impl Task {
    /// The task's name.
    pub fn name(&self) -> &str {
        &self.spec.name
    }

    /// The robot profile the task is written for.
    pub fn robot(&self) -> &str {
        self.spec.robot.as_deref().unwrap_or(DEFAULT_ROBOT)
    }

    /// The robot `reference` (a built-in profile name or a path) in this task's simulated scene
    /// at trial seed `seed`: what a planner or the oracle runs the task on.
    pub fn sim_robot(&self, reference: &str, seed: u64) -> Result<Robot, LoadError> {
        Robot::open(reference, Backing::Scene { scene: &self.scene, origin: &self.scene_location, seed })
    }

    /// Action-chain length of the reference plan: detections included, `taskFinish` not (the
    /// paper's count, which decides the horizon class).
    pub fn length(&self) -> usize {
        self.spec.plan.iter().filter(|s| s.counts()).count()
    }

    /// Short, medium or long.
    pub fn horizon_class(&self) -> HorizonClass {
        HorizonClass::of(self.length())
    }

    /// The distinct skills of the reference plan, in first-use order.
    pub fn skills(&self) -> Vec<&str> {
        let mut out: Vec<&str> = Vec::new();
        for step in &self.spec.plan {
            if !out.contains(&step.skill.as_str()) {
                out.push(&step.skill);
            }
        }
        out
    }

    /// `Err` unless `site` is a site of the task's scene.
    fn known_site(&self, field: String, site: &str) -> Result<(), (String, String)> {
        if self.scene.sites.iter().any(|s| s.name == site) {
            return Ok(());
        }
        let names: Vec<&str> = self.scene.sites.iter().map(|s| s.name.as_str()).collect();
        let known = if names.is_empty() { "the scene has no sites".to_string() } else { names.join(", ") };
        Err((field, format!("'{site}' is not a site of the scene ({known})")))
    }

    /// The scene object with this id.
    pub fn object(&self, id: &str) -> Option<&lightplanner_sim::ObjectSpec> {
        self.scene.objects.iter().find(|o| o.id == id)
    }

    /// The detection label an action step chooses its box by.
    pub fn label_for(&self, step: &PlanStep) -> Option<String> {
        if let Some(label) = &step.label {
            return Some(label.clone());
        }
        let object = self.object(step.target.as_deref()?)?;
        let handle = object.category == Category::Drawer && matches!(step.skill.as_str(), "open" | "close");
        Some(if handle { format!("{} handle", object.name) } else { object.name.clone() })
    }

    /// Load a task by built-in name or path, with its scene, and check it.
    pub fn load(reference: &str) -> Result<Task, Diagnostic> {
        let location = location(reference).ok_or_else(|| Diagnostic {
            file: reference.to_string(),
            field: "-".into(),
            reason: format!("not a built-in task ({}) and not a file", builtin_tasks().join(", ")),
        })?;
        Task::load_from(&location)
    }

    /// A task from a bare instruction in a scene (`run --task TEXT --scene S`): no goal
    /// predicates and no reference plan, so success is the model calling `taskFinish`.
    pub fn adhoc(instruction: &str, scene_location: Location) -> Result<Task, Diagnostic> {
        if instruction.trim().is_empty() {
            return Err(Diagnostic::file("--task", "the instruction is empty"));
        }
        let scene = sim::load_scene(&scene_location)?;
        let spec = TaskSpec {
            schema: None,
            name: "adhoc".into(),
            instruction: instruction.trim().to_string(),
            scene: scene.name.clone(),
            category: TaskCategory::Simple,
            horizon: 0,
            description: None,
            robot: None,
            goal: Vec::new(),
            plan: Vec::new(),
        };
        Ok(Task { spec, location: Location::Disk("adhoc".into()), scene, scene_location, skills: Annotated::default() })
    }

    /// Load the task file at `location`, with its scene, and check it.
    pub fn load_from(location: &Location) -> Result<Task, Diagnostic> {
        let text = location.read_text().map_err(|e| Diagnostic {
            file: location.to_string(),
            field: "-".into(),
            reason: format!("cannot read: {e}"),
        })?;
        Task::from_text(&text, location)
    }

    /// A task from its JSON text (a task `serve` was sent inline), said to be at `location`:
    /// its name must be the file stem, and a scene path resolves against it.
    pub fn from_text(text: &str, location: &Location) -> Result<Task, Diagnostic> {
        let err = |field: &str, reason: String| Diagnostic { file: location.to_string(), field: field.into(), reason };
        let spec = parse(text).map_err(|(field, reason)| err(&field, reason))?;
        let scene_location = if catalog::is_path(&spec.scene) {
            location.sibling(&spec.scene)
        } else {
            catalog::scene(&spec.scene).ok_or_else(|| {
                err(
                    "scene",
                    format!("'{}' is not a built-in scene ({})", spec.scene, catalog::builtin_scenes().join(", ")),
                )
            })?
        };
        let scene = sim::load_scene(&scene_location).map_err(|e| err("scene", format!("{}: {}", e.file, e.reason)))?;
        let skills = robot_skills(spec.robot.as_deref().unwrap_or(DEFAULT_ROBOT)).map_err(|why| err("robot", why))?;
        let mut task = Task { spec, location: location.clone(), scene, scene_location, skills };
        let robot = task.robot().to_string();
        for (i, step) in task.spec.plan.iter_mut().enumerate() {
            if !task.skills.contains(&step.skill) {
                let known: Vec<&str> = task.skills.0.keys().map(String::as_str).collect();
                let why = format!("robot '{robot}' has no skill '{}' ({})", step.skill, known.join(", "));
                return Err(err(&format!("plan[{i}].skill"), why));
            }
            step.role = task.skills.role(&step.skill);
        }
        task.validate().map_err(|(field, reason)| err(&field, reason))?;
        Ok(task)
    }

    /// Rules the schema cannot express: the name is the file stem, ids exist in the scene with
    /// the right category, every step has the fields its skill needs, every detection query
    /// finds something, the plan ends with `taskFinish` and fits the horizon.
    fn validate(&self) -> Result<(), (String, String)> {
        let spec = &self.spec;
        let stem = self.location.file_name();
        let stem = stem.strip_suffix(".json").unwrap_or(&stem);
        if spec.name != stem {
            return Err(("name".into(), format!("is '{}' but the file is '{stem}.json'", spec.name)));
        }
        if spec.instruction.trim().is_empty() {
            return Err(("instruction".into(), "is empty".into()));
        }
        let known = |field: String, id: &str, categories: &[Category]| -> Result<(), (String, String)> {
            let Some(o) = self.object(id) else {
                let ids: Vec<&str> = self.scene.objects.iter().map(|o| o.id.as_str()).collect();
                return Err((
                    field,
                    format!("'{id}' is not an object of scene '{}' ({})", self.scene.name, ids.join(", ")),
                ));
            };
            if !categories.is_empty() && !categories.contains(&o.category) {
                let names: Vec<&str> = categories.iter().map(|c| c.as_str()).collect();
                return Err((field, format!("'{id}' is a {}, expected {}", o.category.as_str(), names.join(" or "))));
            }
            Ok(())
        };
        if spec.goal.is_empty() {
            return Err(("goal".into(), "has no predicates".into()));
        }
        for (i, predicate) in spec.goal.iter().enumerate() {
            for (id, categories) in predicate.requirements() {
                known(format!("goal[{i}].{}", predicate.key()), id, categories)?;
            }
            for site in predicate.sites() {
                self.known_site(format!("goal[{i}].{}", predicate.key()), site)?;
            }
        }
        for (i, step) in spec.plan.iter().enumerate() {
            let at = |f: &str| format!("plan[{i}].{f}");
            let forbid = |f: &str, present: bool| {
                if present { Err((at(f), format!("does not apply to {}", step.skill))) } else { Ok(()) }
            };
            if step.skill != NAVIGATE {
                forbid("site", step.site.is_some())?;
            }
            if step.skill != FACES {
                forbid("id", step.id.is_some())?;
            }
            match step.skill.as_str() {
                NAVIGATE | FACES => {
                    forbid("object", step.object.is_some())?;
                    forbid("target", step.target.is_some())?;
                    forbid("holding", step.holding.is_some())?;
                    forbid("label", step.label.is_some())?;
                    if step.skill == NAVIGATE {
                        let site = step.site.as_deref().ok_or((at("site"), "navigation needs a site".into()))?;
                        self.known_site(at("site"), site)?;
                    } else {
                        let id = step.id.as_deref().ok_or((at("id"), "faceRecognition needs a face id".into()))?;
                        if !self.scene.objects.iter().any(|o| o.face_id.as_deref() == Some(id)) {
                            return Err((at("id"), format!("no person of the scene has face id '{id}'")));
                        }
                    }
                }
                _ if step.is_detection() => {
                    forbid("target", step.target.is_some())?;
                    forbid("holding", step.holding.is_some())?;
                    forbid("label", step.label.is_some())?;
                    let query = step.object.as_deref().ok_or((at("object"), "a detection needs a query".into()))?;
                    let finds = self.scene.objects.iter().any(|o| {
                        perception::matches(query, &o.name, o.category, false)
                            || (o.category == Category::Drawer && perception::matches(query, &o.name, o.category, true))
                    });
                    if !finds {
                        return Err((at("object"), format!("the query '{query}' matches no object of the scene")));
                    }
                }
                _ if step.role == Role::Finish => {
                    forbid("object", step.object.is_some())?;
                    forbid("target", step.target.is_some())?;
                    forbid("holding", step.holding.is_some())?;
                    forbid("label", step.label.is_some())?;
                }
                skill => {
                    forbid("object", step.object.is_some())?;
                    let target = step.target.as_deref().ok_or((at("target"), format!("{skill} needs a target id")))?;
                    let categories: &[Category] = match skill {
                        "pick" => &[Category::Block],
                        "open" | "close" => &[Category::Drawer],
                        "pushButton" => &[Category::Button],
                        "wipe" => &[Category::Stain],
                        "follow" => &[Category::Person],
                        _ => &[],
                    };
                    known(at("target"), target, categories)?;
                    match (skill == PUT, step.holding.as_deref()) {
                        (true, Some(held)) => known(at("holding"), held, &[Category::Block])?,
                        (true, None) => return Err((at("holding"), "put needs the id of the held object".into())),
                        (false, h) => forbid("holding", h.is_some())?,
                    }
                }
            }
        }
        if let Some(i) = self.undetected_step() {
            return Err((
                format!("plan[{i}].target"),
                "no earlier detection step finds this object: a planner would have no box for it".into(),
            ));
        }
        let finish: Vec<&str> = self.skills.with_role(Role::Finish).collect();
        let finish = finish.join(" or ");
        if spec.plan.last().is_none_or(|s| s.role != Role::Finish) {
            return Err(("plan".into(), format!("must end with the finishing skill ({finish})")));
        }
        if let Some(i) = spec.plan.iter().position(|s| s.role == Role::Finish)
            && i + 1 != spec.plan.len()
        {
            return Err((format!("plan[{i}]"), format!("the finishing skill ({finish}) may only be the last step")));
        }
        if spec.horizon < spec.plan.len() {
            return Err((
                "horizon".into(),
                format!("{} is shorter than the plan ({} steps)", spec.horizon, spec.plan.len()),
            ));
        }
        Ok(())
    }
}

impl Task {
    /// The first action step with no detection of its target before it, if any.
    fn undetected_step(&self) -> Option<usize> {
        let plan = &self.spec.plan;
        plan.iter().enumerate().find_map(|(i, step)| {
            let target = self.object(step.target.as_deref()?)?;
            let label = self.label_for(step)?;
            let handle = !label.eq_ignore_ascii_case(&target.name);
            let seen = plan[..i].iter().any(|s| s.sees(target, handle));
            (!seen).then_some(i)
        })
    }
}

/// Whether a call of `skill` (of `role`) with detection query `query` or face id `face` returns
/// boxes that show `object` (`handle`: its drawer handle): the one rule for plan checks and
/// the oracle.
pub fn call_sees(
    skill: &str,
    role: Role,
    query: Option<&str>,
    face: Option<&str>,
    object: &lightplanner_sim::ObjectSpec,
    handle: bool,
) -> bool {
    if skill == FACES {
        return !handle && face.is_some() && face == object.face_id.as_deref();
    }
    role == Role::Detection && query.is_some_and(|q| perception::matches(q, &object.name, object.category, handle))
}

/// The annotations of the skills of robot `reference`, from its profile and pack manifests.
fn robot_skills(reference: &str) -> Result<Annotated, String> {
    let location = catalog::robot(reference).ok_or_else(|| {
        format!(
            "unknown robot '{reference}': not a built-in profile ({}) and not a file",
            catalog::builtin_robots().join(", ")
        )
    })?;
    let profile = RobotProfile::load(&location).map_err(|e| e.to_string())?;
    profile.annotated(&location).map_err(|e| e.to_string())
}

/// Parse a task file's text; errors carry the JSON path of the offending field.
pub fn parse(text: &str) -> Result<TaskSpec, (String, String)> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        (if path == "." { "-".to_string() } else { path }, e.inner().to_string())
    })
}

/// A task by built-in name (`stack-red-on-blue`, or `mobile/...` for a suite's task, from
/// `tasks/`) or by path; a file on disk wins over a built-in of the same name.
pub fn location(reference: &str) -> Option<Location> {
    let path = format!("tasks/{reference}.json");
    let builtin = !reference.ends_with(".json") && catalog::builtin_file(&path).is_some();
    let on_disk = std::path::Path::new(reference).exists();
    if catalog::is_path(reference) && (on_disk || !builtin) {
        return Some(Location::Disk(PathBuf::from(reference)));
    }
    builtin.then_some(Location::Builtin(path))
}

/// The mobile manipulator's tasks (`tasks/mobile/`), by name as `location` takes them.
pub fn mobile_tasks() -> Vec<String> {
    catalog::builtin_files("tasks/mobile/")
        .filter_map(|p| p.strip_prefix("tasks/")?.strip_suffix(".json").map(str::to_string))
        .collect()
}

/// Names of the shipped tasks (files directly in `tasks/`; scenes and later suites live in
/// subfolders).
pub fn builtin_tasks() -> Vec<String> {
    catalog::builtin_files("tasks/")
        .filter_map(|p| {
            p.strip_prefix("tasks/")?.strip_suffix(".json").filter(|n| !n.contains('/')).map(str::to_string)
        })
        .collect()
}

/// Every shipped task, loaded; the first broken one is an error (a build shipped it).
pub fn builtin() -> Result<Vec<Task>, Diagnostic> {
    builtin_tasks().iter().map(|name| Task::load(name)).collect()
}
