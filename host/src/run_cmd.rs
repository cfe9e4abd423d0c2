//! `lightplanner run` and `lightplanner replay`: wire the planner to the terminal — streamed
//! reasoning, each action and its outcome as they happen, operator approval, Ctrl-C — and
//! print the summary (`--json`: only JSON on stdout, the human stream on stderr).

use anyhow::{Context, Result, bail};
use clap::Args;
use lightplanner::capability::sim;
use lightplanner::catalog::Location;
use lightplanner::model::openai::{OpenAiModel, OpenAiOptions};
use lightplanner::model::replay::ReplayModel;
use lightplanner::model::scripted::ScriptedModel;
use lightplanner::model::{Model, ModelSpec};
use lightplanner::oracle::{self, SimTruth};
use lightplanner::planner::memory::MemoryMode;
use lightplanner::planner::parse::ParsedAction;
use lightplanner::planner::prompt::ChatTemplate;
use lightplanner::planner::trace::{Event, TraceWriter};
use lightplanner::planner::{self, Approval, Observer, Planner, RunOptions};
use lightplanner::task::Task;
use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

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
    /// use), gguf:PATH, scripted, replay:TRACE or openai:URL[#model].
    #[arg(long, default_value = "qwen2.5-coder-1.5b-instruct")]
    model: String,
    /// Compact bounded memory, or the whole chat history (the paper's ablation).
    #[arg(long, value_enum, default_value_t = MemoryMode::Compact)]
    memory: MemoryMode,
    /// Box centres and areas in memory (off: the paper-faithful setting).
    #[arg(long, value_parser = ["on", "off"], default_value = "on")]
    derived: String,
    /// Include the one-shot worked example in the system prompt.
    #[arg(long, value_parser = ["on", "off"], default_value = "on")]
    example: String,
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
    local: crate::model_cmd::LocalArgs,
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

/// The terminal: streams tokens, prints actions and outcomes, asks for approval.
struct Terminal {
    out: Box<dyn Write>,
    stop: Arc<AtomicBool>,
}

impl Observer for Terminal {
    fn token(&mut self, text: &str) {
        let _ = write!(self.out, "{text}");
        let _ = self.out.flush();
    }

    fn event(&mut self, event: &Event) {
        let _ = match event {
            Event::Prompt { step, chars, memory_chars, .. } => {
                writeln!(self.out, "\n── step {step} (prompt {chars} chars, memory {memory_chars}) ──")
            }
            Event::ModelOutput { .. } => writeln!(self.out),
            Event::Action { action, parse_error, violations, .. } => match (action, parse_error) {
                (Some(a), _) => {
                    for repair in &a.repairs {
                        let _ = writeln!(self.out, "  (repaired {repair})");
                    }
                    let note = if violations.is_empty() { String::new() } else { " (invalid)".into() };
                    writeln!(self.out, "→ {} {}{note}", a.name, a.arguments)
                }
                (None, Some(e)) => writeln!(self.out, "→ no action: {e}"),
                (None, None) => Ok(()),
            },
            Event::Outcome { outcome, .. } => {
                let status = if outcome.is_success() { "success" } else { "failed" };
                let cause = outcome.cause.map(|c| format!(" [{c}]")).unwrap_or_default();
                let feedback = outcome.feedback.as_deref().unwrap_or("");
                let result = outcome.result.as_ref().map(|r| format!(" {r}")).unwrap_or_default();
                writeln!(self.out, "← {status}{cause} {feedback}{result}")
            }
            _ => Ok(()),
        };
        let _ = self.out.flush();
    }

    fn approve(&mut self, action: &ParsedAction) -> Approval {
        let stdin = std::io::stdin();
        loop {
            eprint!("Run {} {}? [y]es / [n]o / [s]top: ", action.name, action.arguments);
            let mut line = String::new();
            if stdin.lock().read_line(&mut line).unwrap_or(0) == 0 {
                return Approval::Stop;
            }
            match line.trim().to_ascii_lowercase().as_str() {
                "y" | "yes" => return Approval::Yes,
                "n" | "no" => return Approval::No,
                "s" | "stop" => return Approval::Stop,
                _ => eprintln!("answer y, n or s"),
            }
        }
    }

    fn should_stop(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

fn load_task(args: &RunArgs) -> Result<Task> {
    if let Some(path) = &args.task_file {
        return Ok(Task::load_from(&Location::Disk(path.clone()))?);
    }
    let Some(text) = args.task.as_deref() else { bail!("give --task-file FILE, or --task \"TEXT\" with --scene S") };
    match &args.scene {
        Some(scene) => {
            let location = sim::scene_location(scene).with_context(|| {
                format!("--scene: '{scene}' is not a built-in scene ({}) or a file", sim::builtin_scenes().join(", "))
            })?;
            Ok(Task::adhoc(text, location)?)
        }
        None => Task::load(text).with_context(|| "--task without --scene must name a built-in task"),
    }
}

/// `lightplanner run`.
pub fn run(args: RunArgs) -> Result<ExitCode> {
    let task = load_task(&args)?;
    let spec: ModelSpec = args.model.parse()?;
    let robot_name = args.robot.clone().unwrap_or_else(|| task.robot().to_string());
    let robot = oracle::sim_robot(&task, args.seed, &robot_name)?;
    let stop = crate::cli::stop_on_ctrl_c("stopping after this step (Ctrl-C again to quit now)");
    let mut template = match &args.chat_template {
        Some(path) => ChatTemplate::from_file(path)?,
        None => ChatTemplate::chatml(),
    };
    let mut model: Box<dyn Model + '_> = match &spec {
        ModelSpec::Scripted => {
            if task.spec.plan.is_empty() {
                bail!("--model scripted needs a task with a reference plan (--task-file or a built-in task name)");
            }
            Box::new(ScriptedModel::new(&task, Box::new(SimTruth(&robot))))
        }
        ModelSpec::Replay(path) => Box::new(ReplayModel::open(path)?),
        ModelSpec::Gguf(_) | ModelSpec::Registry(_) => {
            let mut local = crate::model_cmd::load(&args.model, &args.local)?;
            local.options.temperature = args.temperature;
            local.options.top_p = args.top_p;
            local.options.seed = args.model_seed;
            local.options.max_tokens = args.max_tokens;
            if args.chat_template.is_none() {
                template = crate::model_cmd::template(&local)?;
            }
            crate::model_cmd::planner_model(local, &args.local)?
        }
        ModelSpec::OpenAi { url, model } => {
            let options = OpenAiOptions {
                stream: !args.no_stream,
                timeout: std::time::Duration::from_secs(args.timeout),
                ..OpenAiOptions::default()
            };
            Box::new(OpenAiModel::new(url, model.clone(), options))
        }
    };
    let max_steps = args.max_steps.unwrap_or(if task.spec.horizon > 0 { task.spec.horizon } else { 20 });
    let options = RunOptions {
        max_steps,
        max_invalid: 3,
        memory: args.memory,
        derived: args.derived == "on",
        example: args.example == "on",
        template,
        seed: args.seed,
        robot: robot_name.clone(),
        approve: args.approve,
        trace_prompts: args.trace_prompts,
        reasoning: true,
        static_skills: false,
        constrain: args.local.constrain,
    };
    let trace = args.trace.as_deref().map(TraceWriter::create).transpose()?;
    let out: Box<dyn Write> = if args.json { Box::new(std::io::stderr()) } else { Box::new(std::io::stdout()) };
    let mut terminal = Terminal { out, stop };
    let summary = Planner::new(&robot, &task, options, trace).run(model.as_mut(), &mut terminal)?;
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
        println!(
            "{}: {} actions re-executed, {} differ; goal {}",
            if report.same { "same" } else { "DIFFERENT" },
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
