//! The LightPlanner loop. Each step ([`Planner::step`]): build the prompt (system + tools +
//! `Task goal` + memory), ask the model, parse one action, validate it against its skill's
//! schema, dispatch it, and return the step's one record, which memory keeps; the loop
//! ([`Planner::run`]) repeats until the finishing skill succeeds or the step limit is reached.
//! A reply that does not parse, names an unknown skill or violates the schema moves nothing: it
//! becomes the step's execution feedback so the model can correct itself (bounded by
//! [`RunOptions::max_invalid`] in a row, counted as retries).

pub mod dispatch;
pub mod grammar;
mod guards;
pub mod prompt;
pub mod references;
pub mod rerun;
pub mod resume;
pub mod templates;

pub use crate::queries::refused_queries;
pub use dispatch::Approval;
pub use guards::looping_skill;
use guards::repeated_effect;

use crate::action::{self, ParsedAction};
use crate::annotation::Role;
use crate::examples::{self, Bank};
use crate::goal::{self, GoalReport};
use crate::memory::{self, Memory, MemoryMode, StepRecord};
use crate::model::chat::{ChatTemplate, Message, TemplateError};
use crate::model::{Model, ModelError, Request};
use crate::outcome::{Cause, Outcome};
use crate::plan;
use crate::robot::{Robot, WorldError};
use crate::schema::HELD_ARGUMENT;
use crate::task::Task;
use crate::trace::{self, Event, PhaseTimes, TraceWriter};
use serde::Serialize;
use std::time::Instant;

/// Most candidate calls `--choose score` scores by default (`--choose-max`).
pub const DEFAULT_CHOOSE_MAX: usize = 6;

/// Whether a plan is written first by default (`--plan`).
pub const DEFAULT_PLAN: bool = false;

/// Worked examples per task by default (`--examples`).
pub const DEFAULT_EXAMPLES: usize = 2;

/// The bank built into the binary, read once.
fn builtin_bank() -> Option<&'static Bank> {
    static BANK: std::sync::OnceLock<Option<Bank>> = std::sync::OnceLock::new();
    BANK.get_or_init(|| Bank::builtin().inspect_err(|e| tracing::warn!(%e, "no built-in bank of worked examples")).ok())
        .as_ref()
}

/// How a run is planned.
pub struct RunOptions {
    /// Most model calls.
    pub max_steps: usize,
    /// Invalid replies (unparsable, unknown skill, schema violation) in a row before giving up.
    pub max_invalid: usize,
    /// Compact or full memory.
    pub memory: MemoryMode,
    /// Box centres and areas in memory.
    pub derived: bool,
    /// Worked examples of other tasks shown before the task (`--examples K`): the `k` most
    /// similar of the bank; 0: none at all. Should the bank hold none, the built-in one-shot
    /// example stands in.
    pub examples: usize,
    /// The bank they come from (`None`: the one built into the binary).
    pub bank: Option<std::sync::Arc<Bank>>,
    /// The chat template.
    pub template: ChatTemplate,
    /// World seed (recorded in the trace).
    pub seed: u64,
    /// Robot profile reference (recorded in the trace).
    pub robot: String,
    /// Ask the observer before each arm action.
    pub approve: bool,
    /// Record each rendered prompt in full in the trace (not only its hash).
    pub trace_prompts: bool,
    /// Ask for the three reasoning levels before each action (off: the action only; the
    /// `reasoning` ablation).
    pub reasoning: bool,
    /// Static skill templates (the `dynamic-skills` ablation): the model names the object and
    /// the host fills its box from the first detection with that label.
    pub static_skills: bool,
    /// How much of each reply a local model's decoder constrains to the step grammar.
    pub constrain: grammar::Constrain,
    /// Offer and run only feasible calls (the `feasibility` ablation turns it off: infeasible
    /// calls are then offered and run, and fail as they would on a robot without the check).
    pub feasible_only: bool,
    /// `--choose score`: once a local model has written a call's name and at most this many of
    /// that skill's feasible calls remain, the rest of the call is the most likely of them;
    /// 0: greedy (`--choose greedy`).
    pub choose_max: usize,
    /// Write a plan before the first action and show it, ticked, in memory (`--plan on`).
    pub plan: bool,
}

impl RunOptions {
    /// The best planner settings for `task` (its horizon as the step limit, else 20): compact
    /// memory with derived attributes, the one-shot example, reasoning, dynamic skill calls, no
    /// approval, prompts hashed in the trace, the full step grammar for local models. Callers
    /// change what they expose.
    pub fn defaults(task: &Task, template: ChatTemplate, seed: u64, robot: &str) -> Self {
        Self {
            max_steps: if task.spec.horizon > 0 { task.spec.horizon } else { 20 },
            max_invalid: 3,
            memory: MemoryMode::Compact,
            derived: true,
            examples: DEFAULT_EXAMPLES,
            bank: None,
            template,
            seed,
            robot: robot.to_string(),
            approve: false,
            trace_prompts: false,
            reasoning: true,
            static_skills: false,
            constrain: grammar::Constrain::default(),
            feasible_only: true,
            choose_max: 0,
            plan: DEFAULT_PLAN,
        }
    }
}

/// Who watches a run: the terminal, a test, a web UI.
pub trait Observer {
    /// Model text as it is generated.
    fn token(&mut self, _text: &str) {}
    /// Each trace event, as it happens.
    fn event(&mut self, _event: &Event) {}
    /// Whether to run an arm action; asked only when approval is on.
    fn approve(&mut self, _action: &ParsedAction) -> Approval {
        Approval::Yes
    }
    /// A resumed run's action that was cut off (`run --resume --approve`): whether to go on,
    /// asked after the camera looked again; `Stop` ends the run before anything moves.
    fn resolve_interrupted(&mut self, _action: &ParsedAction) -> Approval {
        Approval::Yes
    }
    /// Whether the user asked to stop (Ctrl-C); checked between steps.
    fn should_stop(&self) -> bool {
        false
    }
    /// Between steps, before the next prompt: the moment to swap the robot's packs
    /// (`serve`'s live reload); the step that follows sees the new tool list.
    fn before_step(&mut self, _robot: &Robot) {}
}

/// An observer that watches nothing.
pub struct Quiet;
impl Observer for Quiet {}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EndReason {
    /// `taskFinish` succeeded.
    Finished,
    /// The step limit was reached.
    StepLimit,
    /// Too many invalid replies in a row.
    InvalidReplies,
    /// The model gave no reply.
    ModelError,
    /// The operator or Ctrl-C stopped it.
    Stopped,
    /// The emergency stop cut off the running skill; the arm held where it was.
    #[serde(rename = "e-stopped")]
    EStopped,
}

/// The result of one run: the `--json` summary.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Task name.
    pub task: String,
    /// World seed.
    pub seed: u64,
    /// Model spec.
    pub model: String,
    /// The goal is met (and the run finished).
    pub success: bool,
    /// Why it ended.
    pub end: EndReason,
    /// Detail for the end (a model error, the step limit).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
    /// Model calls made.
    pub steps: usize,
    /// Skill calls executed.
    pub actions: usize,
    /// Actions completed before the first failed one, over the task's chain length (paper's CR).
    pub completion_rate: f64,
    /// Replies that moved nothing (parse errors, unknown skills, violations, refusals).
    pub retries: usize,
    /// Of those, calls refused as infeasible now (cause `infeasible`): valid, but a
    /// precondition did not hold or the box showed an object the skill does not act on.
    pub refusals: usize,
    /// Executed skill calls that failed.
    pub failed_actions: usize,
    /// Reference-dialect repairs made (string boxes).
    pub repairs: usize,
    /// The goal checker's report (none for an ad-hoc instruction without goals).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub goal: Option<GoalReport>,
    /// Milliseconds per phase, summed over the run.
    pub times: PhaseTimes,
    /// Wall-clock milliseconds of the whole run.
    pub wall_ms: f64,
}

/// What a run cannot do without: a broken trace file or template, a world that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// The trace could not be written.
    #[error(transparent)]
    Trace(#[from] trace::TraceError),
    /// The chat template failed to render.
    #[error(transparent)]
    Template(#[from] TemplateError),
    /// The simulator could not be read.
    #[error(transparent)]
    World(#[from] WorldError),
}

/// How one step ended.
#[derive(Debug, Clone)]
pub enum Step {
    /// The step is done: its record (what memory keeps) and where its time went.
    Done {
        /// The step's one record.
        record: Box<StepRecord>,
        /// Milliseconds per phase.
        times: PhaseTimes,
    },
    /// The run ends here without a record: the model gave no reply, or the operator stopped it.
    Ended {
        /// Why.
        end: EndReason,
        /// In words.
        detail: String,
    },
}

/// One planner run of `task` on `robot` with `model`.
pub struct Planner<'a> {
    robot: &'a Robot,
    task: &'a Task,
    options: RunOptions,
    trace: Option<TraceWriter>,
    /// The tools as the model sees them.
    tools: Vec<serde_json::Value>,
    /// Every tool with its full parameters (what static templates fill in).
    all_tools: Vec<serde_json::Value>,
    system: String,
    /// The task's worked examples as the user turn shows them (empty: none).
    examples: String,
    /// The plan the model wrote, with its ticks (`--plan on`).
    plan: Option<plan::Plan>,
    /// Plans written so far this run (the first and re-plans).
    plans_written: usize,
}

impl<'a> Planner<'a> {
    /// Prepare a run; `trace` receives every event.
    pub fn new(robot: &'a Robot, task: &'a Task, options: RunOptions, trace: Option<TraceWriter>) -> Self {
        let retrieved = match (&options.bank, options.examples) {
            (_, 0) => String::new(),
            (Some(bank), k) => examples::render(&bank.nearest(&task.spec.instruction, k)),
            (None, k) => {
                builtin_bank().map(|b| examples::render(&b.nearest(&task.spec.instruction, k))).unwrap_or_default()
            }
        };
        let one_shot = options.examples > 0 && retrieved.is_empty();
        let system = prompt::system(options.reasoning, one_shot, options.static_skills);
        let all_tools = robot.tools();
        let tools = if options.static_skills { templates::static_tools(&all_tools) } else { all_tools.clone() };
        Self {
            robot,
            task,
            tools,
            all_tools,
            options,
            trace,
            system,
            examples: retrieved,
            plan: None,
            plans_written: 0,
        }
    }

    /// The tool lists again, when the robot's packs were swapped since they were made.
    fn refresh_tools(&mut self) {
        let all_tools = self.robot.tools();
        if all_tools != self.all_tools {
            self.tools =
                if self.options.static_skills { templates::static_tools(&all_tools) } else { all_tools.clone() };
            self.all_tools = all_tools;
        }
    }

    fn emit(&mut self, observer: &mut dyn Observer, event: Event) -> Result<(), PlanError> {
        if let Some(trace) = &mut self.trace {
            trace.write(&event)?;
        }
        observer.event(&event);
        Ok(())
    }

    /// [`Self::emit`], made durable: the journal's intents and the outcomes that close them.
    fn emit_synced(&mut self, observer: &mut dyn Observer, event: Event) -> Result<(), PlanError> {
        if let Some(trace) = &mut self.trace {
            trace.write_synced(&event)?;
        }
        observer.event(&event);
        Ok(())
    }

    /// The chat for the next step, and the memory part of it.
    fn messages(&self, memory: &Memory) -> (Vec<Message>, String) {
        let mut messages = vec![Message::new("system", &self.system)];
        let instruction = &self.task.spec.instruction;
        match memory.mode() {
            MemoryMode::Compact => {
                let feasibility = self.robot.feasibility();
                let held = match feasibility.holding {
                    Some(false) => None,
                    Some(true) => Some(feasibility.tracked.held_label.as_deref().unwrap_or("an object")),
                    None => feasibility.tracked.held_label.as_deref(),
                };
                let mut text = memory.compact_text(self.options.max_steps, held);
                // After memory, so memory reads as the worked examples' does.
                if let Some(plan) = &self.plan {
                    text = format!("{text}\n{}", plan.render().trim_end());
                }
                let turn = format!("{}{}", self.examples, prompt::user_turn(instruction, &text));
                messages.push(Message::new("user", turn));
                (messages, text)
            }
            MemoryMode::Full => {
                let turn = format!("{}{}", self.examples, prompt::user_turn(instruction, "see the conversation."));
                messages.push(Message::new("user", turn));
                let mut text = String::new();
                for (reply, result) in memory.history() {
                    text.push_str(&reply);
                    text.push('\n');
                    text.push_str(&result);
                    text.push('\n');
                    messages.push(Message::new("assistant", reply));
                    messages.push(Message::new("user", result));
                }
                (messages, text)
            }
        }
    }

    /// Run to the end. Only infrastructure failures are errors; everything the model does
    /// wrong ends up in the summary. A trace that cannot be written stops the run there: an
    /// action whose outcome would go unrecorded must not be followed by more, so the arm is
    /// sent home and the error says so (docs/reliability.md row 25).
    pub fn run(&mut self, model: &mut dyn Model, observer: &mut dyn Observer) -> Result<Summary, PlanError> {
        let result = self.run_steps(model, observer, None);
        self.home_on_trace_error(result)
    }

    /// Take up a run from its journal (`run --resume`): `rebuilt` holds its steps (the robot's
    /// world already rebuilt from them). An action left without an outcome is recorded as
    /// interrupted and the last detection is run again before the model is asked for the next
    /// step; with approval on, the operator is asked whether to go on at all. The trace is the
    /// journal, continued.
    pub fn resume(
        &mut self,
        rebuilt: resume::Rebuilt,
        model: &mut dyn Model,
        observer: &mut dyn Observer,
    ) -> Result<Summary, PlanError> {
        let result = self.run_steps(model, observer, Some(rebuilt));
        self.home_on_trace_error(result)
    }

    fn home_on_trace_error(&self, result: Result<Summary, PlanError>) -> Result<Summary, PlanError> {
        match result {
            Err(PlanError::Trace(mut e)) if !self.robot.estop().is_pressed() => {
                let homed = self.robot.with_backend(|b| b.home().map_err(|e| e.to_string()));
                let how = match homed {
                    Ok(Ok(())) => "the run stopped there and the arm went home".to_string(),
                    Ok(Err(why)) => format!("the run stopped there; sending the arm home failed: {why}"),
                    Err(why) => format!("the run stopped there; sending the arm home failed: {why}"),
                };
                e.reason = format!("{}; {how}", e.reason);
                Err(PlanError::Trace(e))
            }
            other => other,
        }
    }

    /// A fresh run's `start` event, with everything needed to rebuild its world.
    fn start(&mut self, model: &dyn Model, observer: &mut dyn Observer) -> Result<(), PlanError> {
        let o = &self.options;
        let start = Event::Start {
            version: trace::TRACE_VERSION,
            task: self.task.name().to_string(),
            instruction: self.task.spec.instruction.clone(),
            task_ref: (!self.task.spec.plan.is_empty()).then(|| self.task.location.to_string()),
            scene: self.task.scene_location.to_string(),
            robot: o.robot.clone(),
            seed: o.seed,
            model: model.spec(),
            memory: o.memory,
            derived: o.derived,
            max_steps: o.max_steps,
        };
        self.emit(observer, start)?;
        self.robot.check_feasibility(self.options.feasible_only);
        Ok(())
    }

    fn run_steps(
        &mut self,
        model: &mut dyn Model,
        observer: &mut dyn Observer,
        resumed: Option<resume::Rebuilt>,
    ) -> Result<Summary, PlanError> {
        let started = Instant::now();
        let mut totals = PhaseTimes::default();
        let mut end = (EndReason::StepLimit, Some(format!("the step limit ({}) was reached", self.options.max_steps)));
        let (mut memory, first, ended) = match resumed {
            Some(rebuilt) => self.take_up(rebuilt, observer)?,
            None => {
                self.start(model, observer)?;
                let memory = Memory::new(self.options.memory, self.options.derived);
                if self.options.plan {
                    totals.add(&self.write_plan(1, &memory, model, observer)?);
                }
                (memory, 1, None)
            }
        };
        let mut steps = first - 1;
        let ends_now = ended.is_some();
        if let Some((reason, detail)) = ended {
            end = (reason, Some(detail));
        }
        for step in (first..=self.options.max_steps).take_while(|_| !ends_now) {
            if observer.should_stop() {
                end = (EndReason::Stopped, Some("stopped by the user".into()));
                break;
            }
            steps = step;
            match self.step(step, &memory, model, observer)? {
                Step::Ended { end: reason, detail } => {
                    end = (reason, Some(detail));
                    break;
                }
                Step::Done { record, times } => {
                    totals.add(&times);
                    if let Some(plan) = &mut self.plan {
                        plan.tick(&record);
                    }
                    let replan = self.plan.is_some() && plan::asks_to_replan(&record.reply);
                    let finished = record.executed
                        && record.outcome.is_success()
                        && record.skill().is_some_and(|s| self.robot.role(s) == Role::Finish);
                    memory.record(*record);
                    if finished {
                        end = (EndReason::Finished, None);
                        break;
                    }
                    let invalid_in_row = memory.records().iter().rev().take_while(|r| is_retry(r)).count();
                    if invalid_in_row >= self.options.max_invalid {
                        end = (EndReason::InvalidReplies, Some(format!("{invalid_in_row} invalid replies in a row")));
                        break;
                    }
                    if replan && self.plans_written < plan::MAX_PLANS && step < self.options.max_steps {
                        totals.add(&self.write_plan(step + 1, &memory, model, observer)?);
                    }
                }
            }
        }
        let (mut end, mut detail) = end;
        if self.robot.estop().is_pressed() && end != EndReason::Finished {
            // An e-stop between motions: the run ends, and the arm does not move (no homing).
            if end != EndReason::EStopped {
                detail = Some("the emergency stop was pressed; the arm holds where it is".into());
            }
            end = EndReason::EStopped;
        } else if end == EndReason::Stopped {
            let _ = self.robot.with_backend(|b| b.home());
        }
        let summary = self.summary(model, &memory, steps, end, detail, totals, started)?;
        self.emit(observer, Event::End { summary: serde_json::to_value(&summary).expect("summary serializes") })?;
        Ok(summary)
    }

    /// The run's summary from its records: every count is derived from what memory kept.
    #[allow(clippy::too_many_arguments)]
    fn summary(
        &self,
        model: &dyn Model,
        memory: &Memory,
        steps: usize,
        end: EndReason,
        detail: Option<String>,
        times: PhaseTimes,
        started: Instant,
    ) -> Result<Summary, PlanError> {
        let records = memory.records();
        let goal = if self.task.spec.goal.is_empty() {
            None
        } else {
            Some(goal::evaluate(&self.task.spec.goal, &self.robot.world_state()?))
        };
        let success = end == EndReason::Finished && goal.as_ref().is_none_or(GoalReport::achieved);
        // The paper's CR: the chain actions that succeeded before the first failed call.
        let done = memory::executed(records)
            .take_while(|r| r.outcome.is_success())
            .filter(|r| r.skill().is_some_and(|s| self.robot.role(s).counts()))
            .count();
        let length = self.task.length().max(1);
        let completion_rate = if success { 1.0 } else { (done as f64 / length as f64).min(1.0) };
        Ok(Summary {
            task: self.task.name().to_string(),
            seed: self.options.seed,
            model: model.spec(),
            success,
            end,
            detail,
            steps,
            actions: memory::executed(records).count(),
            completion_rate,
            retries: records.iter().filter(|r| is_retry(r)).count(),
            refusals: records.iter().filter(|r| r.outcome.cause == Some(Cause::Infeasible)).count(),
            failed_actions: memory::executed(records).filter(|r| !r.outcome.is_success()).count(),
            repairs: records.iter().filter_map(|r| r.action.as_ref()).map(|a| a.repairs.len()).sum(),
            goal,
            times,
            wall_ms: ms(started),
        })
    }

    /// One step: prompt, reply, parse, validate, dispatch. Returns the step's record, or why
    /// the run ends here.
    pub fn step(
        &mut self,
        step: usize,
        memory: &Memory,
        model: &mut dyn Model,
        observer: &mut dyn Observer,
    ) -> Result<Step, PlanError> {
        observer.before_step(self.robot);
        self.refresh_tools();
        let (messages, memory_text) = self.messages(memory);
        let rendered = self.options.template.render(&messages, &self.tools)?;
        self.emit(
            observer,
            Event::Prompt {
                step,
                sha256: crate::shared::sha256_hex(rendered.as_bytes()),
                chars: rendered.chars().count(),
                text: self.options.trace_prompts.then(|| rendered.clone()),
                memory_chars: memory_text.chars().count(),
                memory: memory_text,
            },
        )?;
        let grammar = self.grammar(&*model, memory, self.options.constrain);
        let choices = (grammar.is_some() && self.options.choose_max > 0).then(|| self.choices(memory));
        let mut request = Request {
            step,
            purpose: crate::model::Purpose::Step,
            messages: &messages,
            tools: &self.tools,
            rendered: &rendered,
            history: memory.records(),
            grammar: grammar.as_deref(),
            choices: choices.as_ref().map(|c| (c, self.options.choose_max)),
        };
        let mut reply = model.generate(&request, &mut |t| observer.token(t));
        // The grammar engine gave up on a mask part way (llguidance's lexer limits: the 0.5B's
        // `unstack-restack-hold-pink` ended there, eval-results/d3a4bb2/q05-unseen): the same
        // step once more under `full`, whose lines are plain bounded text and whose calls are
        // the same feasible ones. The reply streamed so far is dropped with the failed try.
        let plainer = grammar::Constrain::Full;
        if let Err(ModelError::Grammar(why)) = &reply
            && request.grammar.is_some()
            && self.options.constrain != plainer
        {
            tracing::warn!(error = %why, "the step grammar failed; this step is asked again under --constrain full");
            let fallback = self.grammar(&*model, memory, plainer);
            request.grammar = fallback.as_deref();
            reply = model.generate(&request, &mut |t| observer.token(t));
        }
        let reply = match reply {
            Ok(reply) => reply,
            Err(err) => {
                tracing::warn!(gave_up = matches!(err, ModelError::GaveUp(_)), error = %err, "the model gave no reply");
                return Ok(Step::Ended { end: EndReason::ModelError, detail: err.to_string() });
            }
        };
        self.emit(
            observer,
            Event::ModelOutput {
                step,
                text: reply.text.clone(),
                tokens: reply.tokens,
                prefill_ms: reply.prefill_ms,
                decode_ms: reply.decode_ms,
                constraint: reply.constraint.as_ref().map(trace::ConstraintRecord::from_stats),
            },
        )?;
        let mut times = PhaseTimes { prefill_ms: reply.prefill_ms, decode_ms: reply.decode_ms, ..Default::default() };
        let t = Instant::now();
        let parsed = action::parse(&reply.text);
        times.parse_ms = ms(t);
        let mut moved = crate::memory::Moved::default();
        let mut synced = false;
        let (outcome, executed, action) = match parsed {
            Err(err) => {
                self.emit(
                    observer,
                    Event::Action {
                        step,
                        action: None,
                        parse_error: Some(err.clone()),
                        violations: vec![],
                        valid: false,
                        pack: None,
                    },
                )?;
                (Outcome::host_failure("(none)", Cause::InvalidArgs, err.to_string()), false, None)
            }
            Ok(mut action) => {
                if self.options.static_skills {
                    templates::fill_box(&mut action, &self.all_tools, memory);
                }
                let t = Instant::now();
                let checked = dispatch::check(self.robot, &action, &memory.candidates());
                times.validate_ms = ms(t);
                self.emit(observer, dispatch::action_event(self.robot, step, &action, &checked))?;
                // The journal: a motion's intent is on disk, and shown, before the arm moves
                // (serve's stop cuts off a motion that has begun). The approval question and
                // the intent both go to the observer, one after the other.
                let mut intended = false;
                let mut journal_error = None;
                let dispatched = {
                    let shared = std::cell::RefCell::new(&mut *observer);
                    let trace = &mut self.trace;
                    let mut write_intent = |a: &ParsedAction| {
                        let event = Event::Intent { step, skill: a.name.clone() };
                        if let Some(trace) = trace.as_mut()
                            && let Err(e) = trace.write_synced(&event)
                        {
                            let why = e.reason.clone();
                            journal_error = Some(e);
                            return Err(why);
                        }
                        shared.borrow_mut().event(&event);
                        intended = true;
                        Ok(())
                    };
                    let mut ask = |a: &ParsedAction| shared.borrow_mut().approve(a);
                    let approver: Option<dispatch::Approver<'_>> = self.options.approve.then_some(&mut ask);
                    dispatch::dispatch(self.robot, &action, &checked, approver, Some(&mut write_intent))
                };
                if let Some(e) = journal_error {
                    return Err(PlanError::Trace(e));
                }
                let Some(done) = dispatched else {
                    return Ok(Step::Ended { end: EndReason::Stopped, detail: "stopped by the operator".into() });
                };
                if intended {
                    if done.outcome.cause == Some(Cause::Interrupted) {
                        let reason = done.outcome.feedback.clone().unwrap_or_else(|| "the emergency stop".into());
                        self.emit_synced(observer, Event::Interrupted { step, skill: action.name.clone(), reason })?;
                        let detail =
                            format!("the emergency stop cut off {}; the arm holds where it stopped", action.name);
                        return Ok(Step::Ended { end: EndReason::EStopped, detail });
                    }
                    synced = true;
                }
                if let Some(skill_ms) = done.skill_ms {
                    times.skill_ms = skill_ms;
                }
                moved = done.moved;
                (done.outcome, done.executed, Some(action))
            }
        };
        let event = Event::Outcome { step, outcome: outcome.clone(), executed, times };
        if synced {
            self.emit_synced(observer, event)?
        } else {
            self.emit(observer, event)?
        }
        let record = Box::new(StepRecord { step, reply: reply.text, action, outcome, executed, moved });
        Ok(Step::Done { record, times })
    }

    /// The grammar of the next reply, for a model that decodes under one.
    /// Ask the model for the plan before `step` (`--plan on`): the step's own prompt with the
    /// plan request at the end of memory, under the plan grammar for a local model. A reply
    /// without a plan leaves the run as it was (no plan, or the previous one).
    fn write_plan(
        &mut self,
        step: usize,
        memory: &Memory,
        model: &mut dyn Model,
        observer: &mut dyn Observer,
    ) -> Result<PhaseTimes, PlanError> {
        let skills = self.robot.skill_names();
        let Some(finish) = skills.iter().find(|s| self.robot.role(s) == Role::Finish).cloned() else {
            tracing::warn!("no finishing skill: a plan could not end, none is written");
            return Ok(PhaseTimes::default());
        };
        self.plans_written += 1;
        let previous = self.plan.take();
        let (mut messages, _) = self.messages(memory);
        if let Some(turn) = messages.last_mut() {
            turn.content = format!("{}\n{}", turn.content, plan::REQUEST);
        }
        let rendered = self.options.template.render(&messages, &self.tools)?;
        let constrained = self.options.constrain != grammar::Constrain::Off && model.constrains();
        let grammar = constrained.then(|| plan::grammar(&skills, &finish));
        let request = Request {
            step,
            purpose: crate::model::Purpose::Plan,
            messages: &messages,
            tools: &self.tools,
            rendered: &rendered,
            history: memory.records(),
            grammar: grammar.as_deref(),
            choices: None,
        };
        let reply = match model.generate(&request, &mut |t| observer.token(t)) {
            Ok(reply) => reply,
            Err(err) => {
                tracing::warn!(error = %err, "the model wrote no plan");
                self.plan = previous;
                return Ok(PhaseTimes::default());
            }
        };
        let written = plan::Plan::parse(&reply.text, &skills);
        let subgoals = written.as_ref().map_or(0, |p| p.subgoals.len());
        self.plan = written.or(previous);
        let times = PhaseTimes { prefill_ms: reply.prefill_ms, decode_ms: reply.decode_ms, ..Default::default() };
        let event =
            Event::Plan { step, text: reply.text, subgoals, prefill_ms: reply.prefill_ms, decode_ms: reply.decode_ms };
        self.emit(observer, event)?;
        Ok(times)
    }

    fn grammar(&self, model: &dyn Model, memory: &Memory, mode: grammar::Constrain) -> Option<String> {
        if mode == grammar::Constrain::Off || !model.constrains() {
            return None;
        }
        let style = if model.reference_dialect() {
            grammar::Style::Reference
        } else {
            grammar::Style::Native { reasoning: self.options.reasoning }
        };
        let sources = |skill: &str| self.robot.detection_sources(skill);
        let candidates = memory.candidates();
        let feasibility = self.robot.feasibility();
        let only = self.options.feasible_only;
        let is_detection = |skill: &str| self.robot.role(skill) == Role::Detection;
        let looping = looping_skill(memory.records());
        let detector = self.tools.iter().find_map(|t| {
            let name = t.get("function").unwrap_or(t).get("name")?.as_str()?;
            is_detection(name).then(|| name.to_string())
        });
        let compared = crate::queries::compared_kinds(&self.task.spec.instruction);
        let refused = refused_queries(memory.records(), &is_detection, &compared)
            .filter(|(skill, _)| Some(skill) == detector.as_ref())
            .map(|(_, queries)| queries)
            .unwrap_or_default();
        let allowed = crate::queries::query_words(&self.task.spec.instruction, memory.records(), &is_detection);
        let done_on = repeated_effect(memory.records(), &is_detection).and_then(|(skill, args)| {
            let field = self.robot.detection_sources(skill).into_iter().next()?.field;
            let label = feasibility.label_of(&crate::robot::feasible::box_of(args, &field)?)?;
            Some((skill.to_string(), label.to_ascii_lowercase()))
        });
        // Nothing has run yet: the model has seen nothing of the scene, so it cannot know the
        // task is done (the 1.5B finished "Open the drawer" at step 1).
        let blind = !memory.records().iter().any(|r| r.executed);
        // Nor while a part of the instruction is left that no call of its skill has done yet
        // (the 1.5B finished "Wipe the stain, then put ..." after three detections); and once
        // every part is done, finishing is all that is offered (the 1.5B opened the drawer,
        // then closed it; it put the green block on the plate, the last part, and went on
        // looking). A part whose skill this robot lacks leaves finishing to the model.
        let has_tool = |skill: &str| {
            self.tools
                .iter()
                .any(|t| t.get("function").unwrap_or(t).get("name").and_then(|n| n.as_str()) == Some(skill))
        };
        // The parts also come in their order: a later part's skill waits for the ones before.
        let parts = crate::progress::parts(&self.task.spec.instruction)
            .filter(|parts| parts.iter().all(|p| has_tool(p.skill)))
            .map(|parts| crate::progress::resolved(parts, memory.records()));
        let done = parts.as_ref().map(|parts| crate::progress::done(parts, memory.records()));
        let out_of_turn = parts.as_ref().zip(done).map(|(p, d)| crate::progress::out_of_turn(p, d)).unwrap_or_default();
        // A put goes where the next part says: once memory holds a box of that kind, or, for a
        // kind the robot's profile knows (a plate, a bowl), before any is detected too, so the
        // step must look for it first. Holding the green block with no plate detected, the 0.5B
        // put it on the yellow block and finished (`blue-on-red-green-on-plate`, seed 1,
        // d338af1); a put there can only be right once the plate's box is in memory.
        let kinds = self.robot.kinds();
        let places: Vec<String> = parts
            .as_ref()
            .zip(done)
            .map(|(p, d)| crate::progress::next_places(p, d))
            .unwrap_or_default()
            .into_iter()
            .filter(|kind| {
                kinds.kinds_of(kind).is_some()
                    || candidates.iter().any(|c| crate::reasoning::class_of(&c.label).eq_ignore_ascii_case(kind))
            })
            .collect();
        let puts = |skill: &str| {
            self.tools.iter().any(|t| {
                let function = t.get("function").unwrap_or(t);
                function.get("name").and_then(|n| n.as_str()) == Some(skill) && crate::schema::takes_held(function)
            })
        };
        let elsewhere = |skill: &str, label: Option<&str>| {
            !places.is_empty()
                && puts(skill)
                && label.is_some_and(|l| !places.iter().any(|k| crate::reasoning::class_of(l).eq_ignore_ascii_case(k)))
        };
        // And a pick or a put takes only the box the next part names, where its words name one,
        // its object not among what the puts so far put down.
        let placed: Vec<String> = memory
            .records()
            .iter()
            .filter(|r| r.executed && r.outcome.is_success())
            .filter_map(|r| r.held_name().map(str::to_string))
            .collect();
        let targets = parts
            .as_ref()
            .zip(done)
            .and_then(|(p, d)| p.get(d))
            .map(|part| crate::targets::of_part(part, &candidates, &placed))
            .unwrap_or_default();
        let off_target = |skill: &str, label: Option<&str>| {
            let wanted = if puts(skill) {
                targets.place.as_deref()
            } else if skill == "pick" {
                targets.moved.as_deref()
            } else {
                None
            };
            wanted.zip(label).is_some_and(|(w, l)| crate::memory::label_key(w) != crate::memory::label_key(l))
        };
        let progress = parts.as_ref().zip(done).map(|(parts, done)| done >= parts.len());
        let pending = progress == Some(false);
        let all_done = progress == Some(true);
        let feasible = |skill: &str, label: Option<&str>| {
            (!all_done || self.robot.role(skill) == Role::Finish)
                && !out_of_turn.contains(&skill)
                && !elsewhere(skill, label)
                && !off_target(skill, label)
                && looping.as_deref() != Some(skill)
                && done_on.as_ref().is_none_or(|(s, l)| s != skill || label.is_none_or(|x| !x.eq_ignore_ascii_case(l)))
                && !((blind || pending) && self.robot.role(skill) == Role::Finish)
                && (!only || feasibility.allows(skill, label).is_ok())
        };
        // The host's line on the last outcome, unless a plan is kept (its Feedback line is
        // where the model asks to replan).
        let feedback = self.plan.is_none().then(|| crate::reasoning::feedback(memory.records()));
        // And what is left of the task, as the worked examples' goal lines name it.
        let task =
            self.plan.is_none().then(|| crate::progress::remaining(&self.task.spec.instruction, memory.records()));
        let inputs = grammar::StepInputs {
            tools: &self.tools,
            sources: &sources,
            candidates: &candidates,
            bounds: grammar::Bounds::default(),
            facts: memory.latest_facts(),
            feasible: &feasible,
            held: if feasibility.holding == Some(false) { None } else { feasibility.tracked.held_label.as_deref() },
            feedback: feedback.as_deref(),
            looked: detector.as_deref().map(|skill| grammar::Queries {
                skill,
                refused: &refused,
                allowed: (mode == grammar::Constrain::Bound).then_some(allowed.as_slice()),
            }),
            task: task.as_deref(),
        };
        grammar::build(mode, style, &inputs)
    }
}

impl Planner<'_> {
    /// Per skill acting on a detected box, the argument texts of its feasible calls, one per
    /// box memory holds, written as the grammar spells them (`--choose score`). A skill with
    /// arguments no box or held object fills is left to greedy decoding.
    fn choices(&self, memory: &Memory) -> crate::llm::Choices {
        let feasibility = self.robot.feasibility();
        let held = feasibility.tracked.held_label.clone().unwrap_or_else(|| "object".into());
        let candidates = memory.candidates();
        let mut out = crate::llm::Choices::new();
        for tool in &self.tools {
            let function = tool.get("function").unwrap_or(tool);
            let Some(name) = function.get("name").and_then(serde_json::Value::as_str) else { continue };
            let Some(source) = self.robot.detection_sources(name).into_iter().next() else { continue };
            let Some(label_field) = source.label.clone() else { continue };
            let parameters = function.get("parameters");
            let names: Vec<&str> = parameters
                .and_then(|p| p.get("properties"))
                .and_then(serde_json::Value::as_object)
                .map(|p| p.keys().map(String::as_str).collect())
                .unwrap_or_default();
            if !names.iter().all(|n| [source.field.as_str(), label_field.as_str(), HELD_ARGUMENT].contains(n)) {
                continue;
            }
            let mut calls = Vec::new();
            for c in candidates
                .iter()
                .filter(|c| feasibility.allows(name, Some(&c.label)).is_ok() || !self.options.feasible_only)
            {
                let mut args = serde_json::Map::new();
                if names.contains(&HELD_ARGUMENT) {
                    args.insert(HELD_ARGUMENT.into(), held.clone().into());
                }
                args.insert(label_field.clone(), c.label.clone().into());
                args.insert(source.field.clone(), c.box_json());
                let call = action::write_call(name, &serde_json::Value::Object(args), parameters);
                let prefix = format!("{{\"name\": {}, \"arguments\": ", serde_json::Value::from(name));
                if let Some(arguments) = call.strip_prefix(&prefix).and_then(|a| a.strip_suffix('}')) {
                    calls.push(arguments.to_string());
                }
            }
            out.insert(name.to_string(), calls);
        }
        out
    }
}

/// A reply that moved nothing because it was malformed, invalid or infeasible (a retry); an
/// operator's refusal is not one.
fn is_retry(record: &StepRecord) -> bool {
    !record.executed && record.outcome.refused_before_dispatch()
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}
