//! `lightplanner run` and `lightplanner replay`: wire the planner to the terminal — streamed
//! reasoning, each action and its outcome as they happen, operator approval, Ctrl-C — and
//! print the summary (`--json`: only JSON on stdout, the human stream on stderr).

use super::terminal::{Terminal, stop_on_ctrl_c_with_estop};
use anyhow::{Context, Result, bail};
use clap::Args;
use lightplanner::catalog::{self, Location};
use lightplanner::memory::MemoryMode;
use lightplanner::model::openai::OpenAiOptions;
use lightplanner::model::{ModelSpec, OpenOptions};
use lightplanner::planner::resume::{self, Journal};
use lightplanner::planner::{self, Planner, RunOptions};
use lightplanner::task::Task;
use lightplanner::trace::TraceWriter;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Robot profile: a built-in name or a path to a profile .toml (default: the task's
    /// `robot`, else ur3-tabletop).
    #[arg(long)]
    robot: Option<String>,
    /// The instruction, in words (with --scene); or a built-in task name.
    #[arg(long, conflicts_with = "task_file")]
    task: Option<String>,
    /// A task file (instruction, scene, goal predicates): the goal checker decides success.
    #[arg(long)]
    task_file: Option<PathBuf>,
    /// Scene for --task TEXT: a built-in name (blocks-basic) or a path.
    #[arg(long)]
    scene: Option<String>,
    /// World seed: placement jitter and perception noise (0: none).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Where replies come from: a registry name (qwen2.5-coder-1.5b-instruct, pulled on first
    /// use), gguf:PATH, scripted, replay:TRACE or openai:URL[#model]. Default:
    /// qwen2.5-coder-1.5b-instruct, or with --resume the model the journal names.
    #[arg(long)]
    model: Option<String>,
    /// Take up a run whose host died or that was stopped, from the trace it was writing (its
    /// journal): the task, scene, robot, seed, memory mode and step limit are the journal's;
    /// steps with an outcome are not repeated (the simulated world is rebuilt by re-running
    /// them), an action cut off without an outcome is recorded as interrupted and the camera
    /// looks again before anything moves (with --approve the operator decides whether to go
    /// on); the trace is continued.
    #[arg(long, value_name = "TRACE", conflicts_with_all = ["task", "task_file", "scene", "trace"])]
    resume: Option<PathBuf>,
    /// Compact bounded memory, or the whole chat history (the paper's ablation).
    #[arg(long, value_enum, default_value_t = MemoryMode::Compact)]
    memory: MemoryMode,
    /// Box centres and areas in memory (off: the paper-faithful setting).
    #[arg(long, value_parser = ["on", "off"], default_value = "on")]
    derived: String,
    /// Worked examples of other tasks shown before the task: the K most similar of the bank
    /// (generated tasks solved by the oracle), or `off`. Default: the model's profile in the
    /// registry (`off` for a model made by `finetune`, trained without them), else the planner's default.
    #[arg(long, value_parser = parse_examples)]
    examples: Option<Examples>,
    /// A bank of worked examples to retrieve from (`lightplanner bank build`; default: the one
    /// built in).
    #[arg(long)]
    bank: Option<PathBuf>,
    /// Write a plan first: the subgoals as numbered lines before the first action, shown in
    /// memory with those done ticked.
    #[arg(long, value_parser = ["on", "off"], default_value = on_off(lightplanner::planner::DEFAULT_PLAN))]
    plan: String,
    /// The model's chat template: a tokenizer_config.json or a Jinja file (default: built-in
    /// ChatML with Qwen2.5-style tools).
    #[arg(long)]
    chat_template: Option<PathBuf>,
    /// Most model calls (default: the task's horizon, else 20).
    #[arg(long)]
    max_steps: Option<usize>,
    /// Write the run's JSONL trace here.
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Record every rendered prompt in full in the trace.
    #[arg(long)]
    trace_prompts: bool,
    /// Ask before each arm action: yes / no / stop.
    #[arg(long)]
    approve: bool,
    #[command(flatten)]
    local: super::model::LocalArgs,
    /// Sampling temperature (0: greedy).
    #[arg(long, default_value_t = 0.0)]
    temperature: f64,
    /// Nucleus sampling mass, with a temperature.
    #[arg(long)]
    top_p: Option<f64>,
    /// Sampling seed (the world's seed is --seed).
    #[arg(long, default_value_t = 0)]
    model_seed: u64,
    /// Most tokens per reply.
    #[arg(long, default_value_t = 384)]
    max_tokens: usize,
    /// Request non-streaming answers from an openai: model.
    #[arg(long)]
    no_stream: bool,
    /// Model request timeout in seconds (openai:).
    #[arg(long, default_value_t = 120)]
    timeout: u64,
    /// Only the summary JSON on stdout; the human stream goes to stderr.
    #[arg(long)]
    json: bool,
}

/// The model `run` uses when none is given.
pub const DEFAULT_MODEL: &str = "qwen2.5-coder-1.5b-instruct";

/// How a boolean default shows in `--help`.
pub const fn on_off(on: bool) -> &'static str {
    if on { "on" } else { "off" }
}

/// `--examples K|off`.
#[derive(Debug, Clone, Copy)]
pub struct Examples(pub usize);

impl std::fmt::Display for Examples {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0 == 0 { f.write_str("off") } else { write!(f, "{}", self.0) }
    }
}

/// The worked examples a run of `model` shows: `given`, else the model's registry profile,
/// else the planner's default.
pub fn examples_for(model: &str, given: Option<Examples>) -> usize {
    given
        .map(|e| e.0)
        .or_else(|| lightplanner::llm::registry::profile_examples(model))
        .unwrap_or(lightplanner::planner::DEFAULT_EXAMPLES)
}

/// `off` or a count.
pub fn parse_examples(text: &str) -> Result<Examples, String> {
    match text {
        "off" | "0" => Ok(Examples(0)),
        n => n.parse().map(Examples).map_err(|_| format!("'{n}': give a number of examples or `off`")),
    }
}

/// Arguments of `replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The trace to re-execute.
    trace: PathBuf,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Refuse (exit 1) when a step's skill is now served by another pack version or component
    /// than the trace recorded; without it such steps are only warned about.
    #[arg(long)]
    strict: bool,
}

fn load_task(args: &RunArgs) -> Result<Task> {
    if let Some(path) = &args.task_file {
        return Ok(Task::load_from(&Location::Disk(path.clone()))?);
    }
    let Some(text) = args.task.as_deref() else { bail!("give --task-file FILE, or --task \"TEXT\" with --scene S") };
    match &args.scene {
        Some(scene) => {
            let location = catalog::scene(scene).with_context(|| {
                format!(
                    "--scene: '{scene}' is not a built-in scene ({}) or a file",
                    catalog::builtin_scenes().join(", ")
                )
            })?;
            Ok(Task::adhoc(text, location)?)
        }
        None => Task::load(text).with_context(|| "--task without --scene must name a built-in task"),
    }
}

/// `lightplanner run`.
pub fn run(args: RunArgs) -> Result<ExitCode> {
    let journal = args.resume.as_deref().map(Journal::open).transpose()?;
    let setup = journal.as_ref().map(Journal::setup).transpose()?;
    let task = match &setup {
        Some(setup) => setup.task.clone(),
        None => load_task(&args)?,
    };
    let model_name = args.model.clone().or_else(|| setup.as_ref().map(|s| s.model.clone()));
    let model_name = model_name.unwrap_or_else(|| DEFAULT_MODEL.to_string());
    let spec: ModelSpec = model_name.parse()?;
    let robot_name = match &setup {
        Some(setup) => setup.robot.clone(),
        None => args.robot.clone().unwrap_or_else(|| task.robot().to_string()),
    };
    let seed = setup.as_ref().map_or(args.seed, |s| s.seed);
    let robot = task.sim_robot(&robot_name, seed)?;
    let stop = stop_on_ctrl_c_with_estop(
        "stopping after this step (Ctrl-C again: emergency stop, the arm holds where it is)",
        robot.estop(),
    );
    let mut local = args.local.options();
    local.generate.temperature = args.temperature;
    local.generate.top_p = args.top_p;
    local.generate.seed = args.model_seed;
    local.generate.max_tokens = args.max_tokens;
    let openai = OpenAiOptions {
        stream: !args.no_stream,
        timeout: std::time::Duration::from_secs(args.timeout),
        temperature: args.temperature,
        top_p: args.top_p,
        seed: args.model_seed,
        max_tokens: u32::try_from(args.max_tokens).unwrap_or(u32::MAX),
        ..OpenAiOptions::default()
    };
    let options = OpenOptions { local, openai, chat_template: args.chat_template.clone() };
    let mut source = super::model::open(&spec, &options)?;
    let template = source.template().clone();
    let mut model = source.for_task(&task, &robot)?;
    let defaults = RunOptions::defaults(&task, template, seed, &robot_name);
    let options = RunOptions {
        max_steps: args.max_steps.or(setup.as_ref().map(|s| s.max_steps)).unwrap_or(defaults.max_steps),
        memory: setup.as_ref().map_or(args.memory, |s| s.memory),
        derived: setup.as_ref().map_or(args.derived == "on", |s| s.derived),
        examples: examples_for(&model_name, args.examples),
        bank: args.bank.as_deref().map(super::model::open_bank).transpose()?,
        approve: args.approve,
        trace_prompts: args.trace_prompts,
        constrain: args.local.constrain,
        choose_max: args.local.choose_max(),
        plan: args.plan == "on",
        ..defaults
    };
    let out: Box<dyn Write> = if args.json { Box::new(std::io::stderr()) } else { Box::new(std::io::stdout()) };
    let mut terminal = Terminal { out, stop };
    let summary = match journal {
        Some(journal) => {
            robot.check_feasibility(options.feasible_only);
            let rebuilt = resume::rebuild(&robot, &journal, options.memory, options.derived, true)?;
            Planner::new(&robot, &task, options, Some(journal.writer)).resume(rebuilt, model.as_mut(), &mut terminal)?
        }
        None => {
            let trace = args.trace.as_deref().map(TraceWriter::create).transpose()?;
            Planner::new(&robot, &task, options, trace).run(model.as_mut(), &mut terminal)?
        }
    };
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        let verdict = if summary.success { "SUCCESS" } else { "FAILED" };
        println!(
            "\n{verdict}: {} in {} steps ({} actions, {} retries, completion {:.0}%), {:?}{}",
            summary.task,
            summary.steps,
            summary.actions,
            summary.retries,
            summary.completion_rate * 100.0,
            summary.end,
            summary.detail.as_deref().map(|d| format!(": {d}")).unwrap_or_default()
        );
        if let Some(goal) = &summary.goal {
            for check in goal.failed() {
                println!("  not {}: {}", check.predicate, check.reason);
            }
        }
    }
    Ok(if summary.success { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// `lightplanner replay`.
pub fn replay(args: ReplayArgs) -> Result<ExitCode> {
    let report = planner::rerun::rerun(&args.trace)?;
    for change in &report.provenance {
        let now = change.now.as_ref().map_or("no pack".to_string(), |p| {
            format!("{} {} (component {:.12})", p.name, p.version, p.component_sha256)
        });
        eprintln!(
            "{}: step {} ({}): the trace ran {} {} (component {:.12}), now it is {now}",
            if args.strict { "error" } else { "warning" },
            change.step,
            change.skill,
            change.recorded.name,
            change.recorded.version,
            change.recorded.component_sha256
        );
    }
    if args.strict && !report.provenance.is_empty() {
        if args.json {
            println!("{}", serde_json::to_string(&report)?);
        }
        return Ok(ExitCode::from(1));
    }
    match report.seal {
        lightplanner::trace::Seal::Unchained => eprintln!(
            "warning: {} is unchained (trace format version 1): an edit of it cannot be detected",
            args.trace.display()
        ),
        lightplanner::trace::Seal::Broken { line } => eprintln!(
            "error: {}:{line}: the hash chain breaks here: the trace was edited (or keyed with another {})",
            args.trace.display(),
            lightplanner::trace::chain::KEY_VAR
        ),
        lightplanner::trace::Seal::Intact => {}
    }
    for t in &report.tampered {
        eprintln!("error: step {}: {}", t.step, t.reason);
    }
    if !report.complete {
        eprintln!(
            "error: {} is incomplete: it ends before its `end` event (the run was cut off)",
            args.trace.display()
        );
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        for m in &report.mismatches {
            println!(
                "step {}: recorded {}\n         replayed {}",
                m.step,
                serde_json::to_string(&m.recorded)?,
                serde_json::to_string(&m.replayed)?
            );
        }
        let verdict = if report.same {
            "same"
        } else if !report.tampered.is_empty() || matches!(report.seal, lightplanner::trace::Seal::Broken { .. }) {
            "TAMPERED"
        } else if !report.complete {
            "INCOMPLETE"
        } else {
            "DIFFERENT"
        };
        println!(
            "{}: {} actions re-executed, {} differ; goal {}",
            verdict,
            report.actions,
            report.mismatches.len(),
            match report.goal_met {
                Some(true) => "met",
                Some(false) => "not met",
                None => "not checked",
            }
        );
    }
    Ok(if report.same { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
