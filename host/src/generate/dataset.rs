//! `lightplanner dataset`: a LightPlan-style training set made here. Generated tasks (never
//! the shipped suites, [`super::Shipped`]) over random scenes, each run once through the real
//! planner with the oracle as its model at a noisy trial seed, give one sample per planning
//! step: the exact chat the planner rendered (system text, tools, `Task goal: ... Memories:
//! ...`) and the reply the reasoning writer and the oracle wrote for it (three reasoning lines
//! true of the observable state, then the action). Samples are the OpenAI fine-tuning shape
//! (`messages`, `tools`), one JSON object per line, so any trainer reads them.
//!
//! Recovery is taught by faults: a share of the episodes gets one injected at a random step of
//! its plan — an empty detection, a missed grasp or a slipped drawer handle made by the
//! backend ([`crate::capability::faults`]), or a call the host refuses as infeasible (the
//! oracle's model writes it instead of the right one; that reply is not a sample, the replies
//! after it, which read the failure from memory and recover, are).

use super::{GenerateError, Generated};
use crate::annotation::{Condition, Kind, Role};
use crate::capability::faults::{Fault, FaultSwitch, FaultyBackend};
use crate::capability::sim::SimBackend;
use crate::diagnostic::Diagnostic;
use crate::model::chat::{ChatTemplate, Message};
use crate::model::scripted::ScriptedModel;
use crate::model::{Model, ModelError, Reply, Request};
use crate::oracle::{self, Decision, SimTruth};
use crate::planner::{Planner, Quiet, RunOptions};
use crate::robot::{Backing, Robot};
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::path::Path;

/// What to make.
#[derive(Debug, Clone)]
pub struct DatasetOptions {
    /// The robot profile the episodes run on (a built-in name or a path): its packs must have
    /// the skills the generated tasks use.
    pub robot: String,
    /// Episodes (one generated task each).
    pub episodes: usize,
    /// Seed of the tasks, their trial seeds and the faults: the same seed gives the same file.
    pub seed: u64,
    /// Share of the episodes with one injected fault, in [0, 1].
    pub fault_share: f64,
    /// Worked examples in each sample's prompt (0: none, the short profile a fine-tuned model
    /// runs with `--examples off`).
    pub examples: usize,
    /// The templates drawn in turn (a weighted rotation from [`super::templates::weighted`]).
    pub templates: Vec<super::templates::Template>,
}

/// One training sample: the OpenAI fine-tuning line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// System, user, and the assistant's reply last.
    pub messages: Vec<Message>,
    /// The functions the model was shown (OpenAI tools format).
    pub tools: Vec<Value>,
}

/// A sample with what the file does not carry: where it came from and the grammar its reply
/// was written under.
#[derive(Debug, Clone)]
pub struct StepSample {
    /// The line.
    pub sample: Sample,
    /// The planning step (1-based).
    pub step: usize,
    /// The step grammar the planner built for it (Lark).
    pub grammar: Option<String>,
    /// The fault the step before it met, when it follows one: a recovery sample.
    pub after: Option<Injected>,
}

/// A fault as the dataset injected it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Injected {
    /// Made by the backend.
    Backend(Fault),
    /// An infeasible call the host refused.
    Rejected,
}

impl Injected {
    /// The name in summaries.
    pub fn as_str(self) -> &'static str {
        match self {
            Injected::Backend(Fault::EmptyDetection) => "empty-detection",
            Injected::Backend(Fault::MissedGrasp) => "missed-grasp",
            Injected::Backend(Fault::HandleSlip) => "handle-slip",
            Injected::Rejected => "rejected-call",
        }
    }
}

/// One episode: a generated task run once.
#[derive(Debug, Clone)]
pub struct Episode {
    /// The generated task.
    pub task: crate::task::Task,
    /// Its template.
    pub template: &'static str,
    /// The trial seed it ran at.
    pub world_seed: u64,
    /// Whether the goal was reached.
    pub success: bool,
    /// The fault injected, if one was (and fired).
    pub fault: Option<Injected>,
    /// Its samples, in step order.
    pub samples: Vec<StepSample>,
}

/// Counts over a dataset.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Stats {
    /// Episodes run.
    pub episodes: usize,
    /// Of those, reaching their goal (only these give samples).
    pub successful: usize,
    /// Samples written.
    pub samples: usize,
    /// Samples that follow an injected fault.
    pub recovery_samples: usize,
    /// Faults injected (and fired), by kind.
    pub faults: BTreeMap<String, usize>,
}

impl Stats {
    /// Count `episode` (its samples count only when it succeeded).
    pub fn add(&mut self, episode: &Episode) {
        self.episodes += 1;
        if let Some(fault) = episode.fault {
            *self.faults.entry(fault.as_str().to_string()).or_default() += 1;
        }
        if episode.success {
            self.successful += 1;
            self.samples += episode.samples.len();
            self.recovery_samples += episode.samples.iter().filter(|s| s.after.is_some()).count();
        }
    }
}

/// Generate `options.episodes` tasks (in `work`) and run each, handing every episode to
/// `each` as it ends (a failed episode too, with its samples, for counting; only successful
/// ones should be written).
pub fn episodes(
    options: &DatasetOptions,
    work: &Path,
    mut each: impl FnMut(&Episode) -> Result<(), GenerateError>,
) -> Result<(), GenerateError> {
    let generated =
        super::generate_from(&options.templates, super::Turn::EachTask, options.episodes, options.seed, work)?;
    for (i, g) in generated.iter().enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(options.seed.wrapping_mul(0x9E37_79B9).wrapping_add(i as u64));
        let world_seed = 1 + rng.random_range(0..1_000_000u64);
        let faulty = rng.random_bool(options.fault_share.clamp(0.0, 1.0));
        let fault = if faulty { FaultChoice::Random(rng.random_range(0..u64::MAX)) } else { FaultChoice::None };
        let episode = run_episode(g, &options.robot, world_seed, fault, options.examples)?;
        each(&episode)?;
    }
    Ok(())
}

/// Which fault an episode meets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultChoice {
    /// None.
    None,
    /// One suited to a plan step, both drawn from this seed.
    Random(u64),
    /// This one, at the first call for plan step `step` (0-based).
    At {
        /// The plan step.
        step: usize,
        /// The fault.
        fault: Injected,
    },
}

/// Run `generated` on `robot` at `world_seed`, meeting `fault`.
pub fn run_episode(
    generated: &Generated,
    robot: &str,
    world_seed: u64,
    fault: FaultChoice,
    examples: usize,
) -> Result<Episode, GenerateError> {
    let task = &generated.task;
    let sim =
        SimBackend::new(&task.scene, world_seed).map_err(|e| Diagnostic::file(&task.scene_location, e.to_string()))?;
    let switch = FaultSwitch::default();
    let backend = FaultyBackend::new(Box::new(sim), switch.clone());
    let reference = robot;
    let robot = Robot::open(reference, Backing::Given(Box::new(backend)))?;
    let missing: Vec<&str> = task.skills().into_iter().filter(|s| robot.pack_of(s).is_none()).collect();
    if !missing.is_empty() {
        return Err(Diagnostic::new(
            &robot.location,
            "packs",
            format!(
                "robot '{}' lacks the skills {} that the generated tasks use (it has {})",
                robot.profile.name,
                missing.join(", "),
                robot.skill_names().join(", ")
            ),
        )
        .into());
    }
    let plan = match fault {
        FaultChoice::None => None,
        FaultChoice::Random(seed) => choose_fault(&robot, task, seed),
        FaultChoice::At { step, fault } => Some(FaultPlan { step, fault }),
    };
    let mut model = Recording {
        inner: ScriptedModel::new(task, Box::new(SimTruth(&robot))),
        truth: SimTruth(&robot),
        task,
        robot: &robot,
        switch: &switch,
        plan,
        samples: Vec::new(),
        pending: None,
        injected: None,
    };
    let options = RunOptions { examples, ..RunOptions::defaults(task, ChatTemplate::chatml(), world_seed, reference) };
    let summary = Planner::new(&robot, task, options, None).run(&mut model, &mut Quiet);
    let success = summary.is_ok_and(|s| s.success);
    Ok(Episode {
        task: task.clone(),
        template: generated.template,
        world_seed,
        success,
        fault: model.injected,
        samples: model.samples,
    })
}

/// Where and what to inject: at the first call for plan step `step`.
#[derive(Debug, Clone, Copy)]
struct FaultPlan {
    step: usize,
    fault: Injected,
}

/// A fault for one of `task`'s plan steps that suits its skill (by the skills' annotations: a
/// detection can come back empty, a grasp of an object or a handle can miss, a handle can slip,
/// a call on a detected box can be answered by a refused one).
fn choose_fault(robot: &Robot, task: &crate::task::Task, seed: u64) -> Option<FaultPlan> {
    let annotated = robot.annotated();
    let mut options = Vec::new();
    for (i, step) in task.spec.plan.iter().enumerate() {
        let Some(a) = annotated.of(&step.skill) else { continue };
        if a.role == Role::Detection {
            options.push(FaultPlan { step: i, fault: Injected::Backend(Fault::EmptyDetection) });
        }
        let grasps = a.requires.contains(&Condition::HandEmpty)
            && (a.acts_on.contains(&Kind::Graspable) || a.acts_on.contains(&Kind::Handle));
        if grasps {
            options.push(FaultPlan { step: i, fault: Injected::Backend(Fault::MissedGrasp) });
        }
        if a.acts_on.contains(&Kind::Handle) {
            options.push(FaultPlan { step: i, fault: Injected::Backend(Fault::HandleSlip) });
        }
        if a.role == Role::Motion && step.target.is_some() {
            options.push(FaultPlan { step: i, fault: Injected::Rejected });
        }
    }
    if options.is_empty() {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Some(options[rng.random_range(0..options.len())])
}

/// The oracle as a model that keeps each request and reply as a sample, and injects the
/// episode's fault.
struct Recording<'a> {
    inner: ScriptedModel<'a>,
    truth: SimTruth<'a>,
    task: &'a crate::task::Task,
    robot: &'a Robot,
    switch: &'a FaultSwitch,
    plan: Option<FaultPlan>,
    samples: Vec<StepSample>,
    /// The fault armed or written at the step just replied to.
    pending: Option<Injected>,
    injected: Option<Injected>,
}

impl Recording<'_> {
    /// The fault armed at the last step, if it fired (a backend fault fires only when the skill
    /// makes the call it applies to).
    fn settle(&mut self) -> Option<Injected> {
        let pending = self.pending.take()?;
        let fired = match pending {
            Injected::Rejected => true,
            // Taken by the call it applies to, or still armed: the skill never made that call.
            Injected::Backend(_) => self.switch.disarm().is_none(),
        };
        if fired {
            self.injected = Some(pending);
        }
        fired.then_some(pending)
    }

    /// A call the host will refuse now: a skill whose precondition on the gripper fails, on the
    /// box the right call used.
    fn refused_call(&self, right: &oracle::Action) -> Option<String> {
        let field = self.robot.detection_sources(&right.skill).first()?.field.clone();
        let bbox = right.args.get(&field)?.clone();
        let name = ["object", "object2"].iter().find_map(|k| right.args.get(*k)?.as_str()).unwrap_or("object");
        let holding = self.robot.gripper_holding()?;
        let fails = if holding { Condition::HandEmpty } else { Condition::Holding };
        let annotated = self.robot.annotated();
        let (skill, _) = annotated.0.iter().find(|(skill, a)| {
            a.requires.contains(&fails) && !self.robot.detection_sources(skill).is_empty() && **skill != right.skill
        })?;
        let schema = self.robot.pack_of(skill)?.schemas[skill.as_str()].parameters().clone();
        let box_field = self.robot.detection_sources(skill).first()?.field.clone();
        let mut args = serde_json::Map::new();
        for key in schema.get("required").and_then(Value::as_array).into_iter().flatten().filter_map(Value::as_str) {
            let value = if key == box_field { bbox.clone() } else { json!(name) };
            args.insert(key.to_string(), value);
        }
        Some(crate::action::write_call(skill, &Value::Object(args), Some(&schema)))
    }
}

impl Model for Recording<'_> {
    fn spec(&self) -> String {
        "scripted+dataset".into()
    }

    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        let after = self.settle();
        let mut reply = self.inner.generate(request, &mut |_| {})?;
        let decided = oracle::next_action(self.task, request.history, &self.truth).ok();
        // The step grammar leaves out a skill that loops (the planner's loop guard); the
        // oracle may want a detection after two noisy misses. Its reply would then be one no
        // constrained model can write, so the episode ends here and is not written.
        let is_detection = |skill: &str| self.robot.role(skill) == Role::Detection;
        let banned = crate::planner::looping_skill(request.history);
        if let (Some(banned), Some(Decision::Act(action))) = (&banned, &decided)
            && *banned == action.skill
        {
            return Err(ModelError::GaveUp(format!("a third {banned} in a row, which the step grammar refuses")));
        }
        let compared = crate::queries::compared_kinds(&self.task.spec.instruction);
        let refused = crate::queries::refused_queries(request.history, &is_detection, &compared);
        if let (Some((skill, refused)), Some(Decision::Act(action))) = (&refused, &decided)
            && *skill == action.skill
            && let Some(query) = crate::schema::first_object_name(&action.args)
            && crate::queries::is_refused(query, refused)
        {
            return Err(ModelError::GaveUp(format!("{skill} \"{query}\", which the step grammar refuses")));
        }
        // Nor a query no word of the instruction or of a detection so far names (the oracle
        // knows the hidden block is the gold one; a model cannot).
        if let Some(Decision::Act(action)) = &decided
            && is_detection(&action.skill)
            && let Some(query) = crate::schema::first_object_name(&action.args)
            && !crate::queries::query_words(&self.task.spec.instruction, request.history, &is_detection)
                .iter()
                .any(|name| name == query)
        {
            return Err(ModelError::GaveUp(format!(
                "{} \"{query}\", a name the step grammar does not offer",
                action.skill
            )));
        }
        let due = match (self.plan, &decided) {
            (Some(plan), Some(Decision::Act(action))) if self.injected.is_none() && action.step == plan.step => {
                self.plan = None;
                Some((plan.fault, action.clone()))
            }
            _ => None,
        };
        let mut keep = true;
        match due {
            Some((Injected::Backend(fault), _)) => {
                self.switch.arm(fault);
                self.pending = Some(Injected::Backend(fault));
            }
            Some((Injected::Rejected, action)) => {
                if let Some(call) = self.refused_call(&action) {
                    let lines = reply.text.split("\n[action]").next().unwrap_or_default().to_string();
                    reply.text = format!("{lines}\n[action]{call}[/action]");
                    self.pending = Some(Injected::Rejected);
                    keep = false;
                }
            }
            None => {}
        }
        if keep {
            let mut messages = request.messages.to_vec();
            messages.push(Message::new("assistant", reply.text.clone()));
            self.samples.push(StepSample {
                sample: Sample { messages, tools: request.tools.to_vec() },
                step: request.step,
                grammar: request.grammar.map(str::to_string),
                after,
            });
        }
        on_token(&reply.text);
        Ok(reply)
    }

    /// So the planner builds each step's grammar, which the sample keeps for checking.
    fn constrains(&self) -> bool {
        true
    }
}
