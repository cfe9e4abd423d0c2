//! The `scripted` oracle: executes a task's reference plan through the real skill path
//! (`Robot::call`, the WASM skills, the simulator), exactly as a planner would, to prove every
//! shipped task is solvable and to give later planners a baseline and a scripted model.
//!
//! It is a step function, [`next_action`]: given the task, the history of calls and their
//! outcomes, and privileged ground truth, it decides the next call. Boxes come only from the
//! detections in the history; ground truth only says which object a box belongs to (a planner
//! must infer that from labels and geometry). When the latest detection missed the target —
//! perception noise under seeds other than 0 — it detects again, a bounded number of times.
//! When its own call fails (a missed grasp, a slipped handle: faults the dataset injects), it
//! detects again and retries once ([`MAX_RETRIES`]); a second failure stops it.

use crate::annotation::Role;
use crate::capability::sim::SimBackend;
use crate::goal::{self, GoalReport};
use crate::memory::{StepRecord, executed};
use crate::queries::{is_refused, query_words};
use crate::robot::{LoadError, Robot, UnknownSkill, WorldError};
use crate::task::{PUT, Task, call_sees};
use lightplanner_sim::{Category, ObjectState, Shape, World};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

/// Detections repeated for one plan step before the oracle gives up (a 10% miss rate makes
/// four misses in a row a 1-in-10,000 event).
pub const MAX_REDETECTIONS: usize = 3;
/// Failed calls of one plan step's own skill (a missed grasp, a slipped handle) the oracle
/// recovers from by detecting again and calling once more; the next failure is final.
pub const MAX_RETRIES: usize = 1;

/// How far outside an object's outline a box centre may land and still count as that object
/// (metres): the box jitter of noisy perception is about 2 mm on the table.
const OWNER_TOLERANCE: f64 = 0.004;
/// How far a drawer's handle sticks out of its tray front (mirrors the simulator's body model).
const HANDLE_DEPTH: f64 = 0.025;

/// A call the oracle decided on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Action {
    /// The skill to call.
    pub skill: String,
    /// Its arguments, as a planner would write them.
    pub args: Value,
    /// The plan step it serves (index into the plan).
    pub step: usize,
    /// Whether this is a detection repeated because the previous one missed the target.
    pub redetect: bool,
}

/// What the oracle does next.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Decision {
    /// Call this.
    Act(Action),
    /// The plan is complete.
    Done,
}

/// Why the oracle cannot go on: a skill failed, or the target kept being missed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[error("plan step {step} ({skill}): {reason}")]
pub struct Stuck {
    /// The plan step it was on.
    pub step: usize,
    /// That step's skill.
    pub skill: String,
    /// What went wrong.
    pub reason: String,
}

/// Privileged knowledge of the world: which scene object a box belongs to.
pub trait GroundTruth {
    /// The id of the object whose surface is at the centre of `bbox` (what a skill acting on
    /// that box would reach), if any.
    fn owner(&self, bbox: [f64; 4]) -> Option<String>;
}

impl GroundTruth for World {
    fn owner(&self, bbox: [f64; 4]) -> Option<String> {
        object_at(self, bbox)
    }
}

/// Ground truth read from a robot's simulator backend (on its thread).
pub struct SimTruth<'a>(pub &'a Robot);

impl GroundTruth for SimTruth<'_> {
    fn owner(&self, bbox: [f64; 4]) -> Option<String> {
        self.0
            .with_backend(move |b| b.as_any_mut().downcast_mut::<SimBackend>().and_then(|s| object_at(&s.world, bbox)))
            .ok()
            .flatten()
    }
}

/// The object a box's centre pixel lands on: deproject it with the depth map, then find the
/// object whose outline and height range contain that point (the innermost one when nested,
/// e.g. a block in a bowl). A drawer's outline includes its pulled-out tray and handle.
pub fn object_at(world: &World, bbox: [f64; 4]) -> Option<String> {
    let p = world.pixel_to_point((bbox[0] + bbox[2]) / 2.0, (bbox[1] + bbox[3]) / 2.0).ok()?;
    let state = world.state();
    state
        .objects
        .iter()
        .filter(|o| !o.held && covers(o, p))
        .max_by(|a, b| {
            let gap = |o: &ObjectState| (o.position[2] + o.shape.height() - p[2]).abs();
            a.position[2].total_cmp(&b.position[2]).then(gap(b).total_cmp(&gap(a)))
        })
        .map(|o| o.id.clone())
}

fn covers(o: &ObjectState, p: [f64; 3]) -> bool {
    let (bottom, top) = (o.position[2], o.position[2] + o.shape.height());
    if p[2] < bottom - OWNER_TOLERANCE || p[2] > top + OWNER_TOLERANCE {
        return false;
    }
    let (dx, dy) = (p[0] - o.position[0], p[1] - o.position[1]);
    let (s, c) = o.yaw.sin_cos();
    let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
    let t = OWNER_TOLERANCE;
    match o.shape {
        Shape::Cylinder { radius, .. } => lx.hypot(ly) <= radius + t,
        Shape::Cuboid { sx, sy, .. } => {
            let front = if o.category == Category::Drawer {
                sx / 2.0 + o.drawer.map_or(0.0, |d| d.extension) + HANDLE_DEPTH
            } else {
                sx / 2.0
            };
            lx >= -front - t && lx <= sx / 2.0 + t && ly.abs() <= sy / 2.0 + t
        }
    }
}

/// How far a history has got through the plan.
struct Progress<'h> {
    /// The plan step to do next.
    cursor: usize,
    /// Calls spent on that step so far.
    tries: usize,
    /// The step's own call, if it failed last: the oracle detects again and retries, up to
    /// [`MAX_RETRIES`] times.
    failed: Option<&'h StepRecord>,
    /// How many of the step's own calls failed.
    failures: usize,
}

fn query_of(turn: &StepRecord) -> Option<&str> {
    turn.arguments().get("object").and_then(Value::as_str)
}

fn progress<'h>(task: &Task, history: &'h [StepRecord]) -> Progress<'h> {
    let plan = &task.spec.plan;
    let mut p = Progress { cursor: 0, tries: 0, failed: None, failures: 0 };
    // A plan's detection whose query the step grammar refuses when it is due is passed over:
    // memory holds the boxes it would return (nothing moved them since,
    // `queries::refused_queries`), and no constrained model could ask it.
    let is_detection = |skill: &str| task.skills.role(skill) == Role::Detection;
    let compared = crate::queries::compared_kinds(&task.spec.instruction);
    let pass_refused = |p: &mut Progress<'h>, seen: &[StepRecord]| {
        while p.tries == 0
            && let Some(step) = plan.get(p.cursor)
            && step.is_detection()
            && let Some((_, refused)) = crate::queries::refused_queries(seen, &is_detection, &compared)
            && step.object.as_deref().is_some_and(|query| is_refused(query, &refused))
        {
            p.cursor += 1;
        }
    };
    for (at, turn) in history.iter().enumerate().filter(|(_, t)| t.executed) {
        pass_refused(&mut p, &history[..at]);
        let Some(step) = plan.get(p.cursor) else { break };
        p.tries += 1;
        let own = turn.skill() == Some(step.skill.as_str())
            && (!step.is_detection() || query_of(turn) == step.object.as_deref());
        if own && turn.outcome.is_success() {
            p = Progress { cursor: p.cursor + 1, tries: 0, failed: None, failures: 0 };
        } else if own && !step.is_detection() {
            p.failed = Some(turn);
            p.failures += 1;
        }
    }
    pass_refused(&mut p, history);
    p
}

/// The next call for `task` given everything called so far. `Err` when the plan cannot go on.
pub fn next_action(task: &Task, history: &[StepRecord], truth: &dyn GroundTruth) -> Result<Decision, Stuck> {
    let p = progress(task, history);
    let Some(step) = task.spec.plan.get(p.cursor) else { return Ok(Decision::Done) };
    let stuck = |reason: String| Stuck { step: p.cursor, skill: step.skill.clone(), reason };
    if let Some(turn) = p.failed
        && p.failures > MAX_RETRIES
    {
        let said = turn.outcome.feedback.as_deref().unwrap_or("no feedback");
        return Err(stuck(format!("the skill failed: {said}")));
    }
    if step.is_detection() && p.tries > MAX_REDETECTIONS {
        return Err(stuck(format!("the detection failed {} times", p.tries)));
    }
    let act = |skill: &str, args: Value, redetect: bool| {
        Ok(Decision::Act(Action { skill: skill.to_string(), args, step: p.cursor, redetect }))
    };
    if step.is_detection() {
        return act(&step.skill, json!({ "object": step.object }), p.tries > 0);
    }
    if let Some(site) = &step.site {
        return act(&step.skill, json!({ "site": site }), false);
    }
    if let Some(id) = &step.id {
        return act(&step.skill, json!({ "id": id }), false);
    }
    let Some(target) = step.target.as_deref() else { return act(&step.skill, json!({}), false) };
    let (object, label) = match (task.object(target), task.label_for(step)) {
        (Some(o), Some(l)) => (o, l),
        _ => return Err(stuck(format!("'{target}' is not an object of the scene"))),
    };
    let handle = !label.eq_ignore_ascii_case(&object.name);
    let latest = executed(history).rev().find(|t| {
        let face = t.arguments().get("id").and_then(Value::as_str);
        let skill = t.skill().unwrap_or_default();
        call_sees(skill, task.skills.role(skill), query_of(t), face, object, handle)
    });
    let detect_again = |query: Option<&str>| {
        if p.tries >= MAX_REDETECTIONS {
            let reason = format!("no detection found '{label}' ({target}) after {} re-detections", p.tries);
            return Err(stuck(reason));
        }
        // The detection skill the plan used last before this step, else the robot's first.
        let earlier = task.spec.plan[..p.cursor].iter().rev().find(|s| s.is_detection()).map(|s| s.skill.as_str());
        let Some(detect) = earlier.or_else(|| task.skills.with_role(Role::Detection).next()) else {
            return Err(stuck(format!("no detection has found '{label}' and the robot has no detection skill")));
        };
        act(detect, json!({ "object": query.unwrap_or(&label) }), true)
    };
    let Some(detection) = latest else { return detect_again(None) };
    // A query that found something is not asked again at once (the step grammar refuses it,
    // `queries::refused_queries`): right after one, ask by the target's label, else its kind,
    // where that is a name the step grammar offers (`queries::query_words`).
    let redetect = || {
        let asked = query_of(detection);
        let just_found =
            executed(history).next_back().is_some_and(|l| std::ptr::eq(l, detection)) && detection.outcome.is_success();
        let kind = crate::reasoning::class_of(&label);
        let is_detection = |skill: &str| task.skills.role(skill) == Role::Detection;
        // Nor a query nothing has moved the objects of since it was asked: looking for "drawer"
        // again after a put into the open drawer whose look had not shown the handle
        // (`green-block-in-drawer` at seed 2).
        let compared = crate::queries::compared_kinds(&task.spec.instruction);
        let mut refused =
            crate::queries::refused_queries(history, &is_detection, &compared).map(|(_, r)| r).unwrap_or_default();
        let stale = asked.is_some_and(|q| is_refused(q, &refused));
        refused.extend(asked.map(str::to_string));
        // By a name a model could ask too: the target's label once a detection showed it.
        let names = query_words(&task.spec.instruction, history, &is_detection);
        let offered = |q: &&str| !is_refused(q, &refused) && names.iter().any(|n| n == q);
        let query = if just_found || stale { [label.as_str(), kind].into_iter().find(offered) } else { asked };
        detect_again(query.or(asked))
    };
    // After a failed call the world may have changed (a nudged object, a half-open drawer):
    // look again before the retry.
    let at = |record: &StepRecord| history.iter().position(|r| std::ptr::eq(r, record));
    if p.failed.is_some_and(|f| at(f) > at(detection)) {
        return redetect();
    }
    let Some(found) = detection.outcome.result.as_ref().and_then(Value::as_array) else { return redetect() };
    let chosen = found.iter().find(|d| {
        d.get("label").and_then(Value::as_str).is_some_and(|l| l.eq_ignore_ascii_case(&label))
            && pixel_box(d).is_some_and(|b| truth.owner(b).as_deref() == Some(target))
    });
    let Some(chosen) = chosen else { return redetect() };
    let bbox = chosen["box"].clone();
    let args = if step.skill == PUT {
        let held = step.holding.as_deref().and_then(|h| task.object(h)).map_or("", |o| o.name.as_str());
        json!({ "object1": held, "object2": object.name, "box": bbox })
    } else {
        json!({ "object": object.name, "box": bbox })
    };
    act(&step.skill, args, false)
}

fn pixel_box(detection: &Value) -> Option<[f64; 4]> {
    let b = detection.get("box")?.as_array()?;
    if b.len() != 4 {
        return None;
    }
    let mut out = [0.0; 4];
    for (slot, v) in out.iter_mut().zip(b) {
        *slot = v.as_f64()?;
    }
    Some(out)
}

/// Why an oracle run could not even start or read its world.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The robot (profile, scene or packs) did not load.
    #[error(transparent)]
    Robot(#[from] LoadError),
    /// The plan names a skill the robot lacks.
    #[error(transparent)]
    Skill(#[from] UnknownSkill),
    /// The simulated world could not be read.
    #[error(transparent)]
    World(#[from] WorldError),
}

/// One task executed by the oracle.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Run {
    /// The task's name.
    pub task: String,
    /// Trial seed.
    pub seed: u64,
    /// Every call, in order.
    pub steps: Vec<StepRecord>,
    /// How many of those calls were detections repeated after a miss.
    pub redetections: usize,
    /// Whether the whole plan was executed.
    pub completed: bool,
    /// Why it stopped early, if it did.
    pub stuck: Option<Stuck>,
    /// The goal checker's verdict on the final state.
    pub goal: GoalReport,
}

impl Run {
    /// The plan ran to its end and the goal holds.
    pub fn success(&self) -> bool {
        self.completed && self.stuck.is_none() && self.goal.achieved()
    }

    /// The calls made, as (skill, args) pairs: the concrete plan a scripted model replays.
    pub fn decisions(&self) -> Vec<(String, Value)> {
        self.steps.iter().filter_map(|t| Some((t.skill()?.to_string(), t.arguments().clone()))).collect()
    }
}

/// Execute `task` on `robot` (fresh, in the task's scene) and judge the final state.
pub fn run(robot: &Robot, task: &Task) -> Result<Run, RunError> {
    let truth = SimTruth(robot);
    let mut steps: Vec<StepRecord> = Vec::new();
    let mut stuck = None;
    let mut completed = false;
    let mut redetections = 0;
    for _ in 0..=task.spec.plan.len() * (MAX_REDETECTIONS + 1) {
        match next_action(task, &steps, &truth) {
            Ok(Decision::Done) => {
                completed = true;
                break;
            }
            Ok(Decision::Act(action)) => {
                let _span = tracing::info_span!("oracle_step", step = action.step, skill = %action.skill).entered();
                redetections += usize::from(action.redetect);
                let outcome = robot.call(&action.skill, &action.args)?;
                steps.push(StepRecord::call(steps.len() + 1, &action.skill, action.args, outcome));
            }
            Err(why) => {
                stuck = Some(why);
                break;
            }
        }
    }
    let state = robot.world_state()?;
    Ok(Run {
        task: task.name().to_string(),
        seed: state.seed,
        steps,
        redetections,
        completed,
        stuck,
        goal: goal::evaluate(&task.spec.goal, &state),
    })
}

/// Load a robot for `task` at `seed` and run the oracle on it.
pub fn solve(task: &Task, seed: u64, robot: &str) -> Result<Run, RunError> {
    run(&task.sim_robot(robot, seed)?, task)
}
