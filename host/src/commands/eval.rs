//! `lightplanner eval`: run a suite for several seeds with one model (and optionally one
//! ablation), judge every episode, print the paper's Table II layout, and write traces,
//! `summary.json` and two SVG plots under `--out`. Finished episodes are stored one file each,
//! so running the same command again after an interruption continues where it stopped.

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use lightplanner::eval::report::Report;
use lightplanner::eval::{Ablation, Episode, EpisodeObserver, OutDir, Suite, plot};
use lightplanner::model::{ModelSpec, OpenOptions, Source};
use lightplanner::planner::{Observer, Planner, RunOptions};
use lightplanner::task::{HorizonClass, Task};
use lightplanner::trace::TraceWriter;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Arguments of `eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A built-in suite (lightplan-sim, lightplan-sim-unseen) or a folder of task files.
    #[arg(long, default_value = "lightplan-sim")]
    suite: String,
    /// Where replies come from: scripted, a registry name, gguf:PATH, openai:URL[#model].
    #[arg(long)]
    model: String,
    /// Trials per task: seeds 1..=N (perturbed placements and perception).
    #[arg(long, default_value_t = 3)]
    trials: u64,
    /// Explicit seeds instead of 1..=trials, e.g. `--seeds 1,2,3`.
    #[arg(long, value_delimiter = ',')]
    seeds: Vec<u64>,
    /// Turn one planner feature off (the paper's Table IV), or flip one of our levers from the
    /// settings given (examples, feasibility, plan, choice).
    #[arg(long, value_enum)]
    ablate: Option<Ablation>,
    /// Worked examples shown per task (the K most similar of the bank), or `off`. Default:
    /// the model's profile in the registry (`off` for a model made by `finetune`), else the planner's default.
    #[arg(long, value_parser = super::run::parse_examples)]
    examples: Option<super::run::Examples>,
    /// A bank of worked examples (default: the built-in one).
    #[arg(long)]
    bank: Option<PathBuf>,
    /// Write a plan first (see `run --help`).
    #[arg(long, value_parser = ["on", "off"], default_value = super::run::on_off(lightplanner::planner::DEFAULT_PLAN))]
    plan: String,
    /// Only these tasks (comma-separated names).
    #[arg(long, value_delimiter = ',')]
    tasks: Vec<String>,
    /// Only tasks of this horizon class.
    #[arg(long, value_parser = ["short", "medium", "long"])]
    horizon: Option<String>,
    /// Results folder (default: eval/SUITE__MODEL[__no-ABLATION]); an interrupted run in it
    /// resumes.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Robot profile.
    #[arg(long, default_value = "ur3-tabletop")]
    robot: String,
    /// Most tokens per reply for local models.
    #[arg(long, default_value_t = 384)]
    max_tokens: usize,
    #[command(flatten)]
    local: super::model::LocalArgs,
    /// Print the summary as JSON (the table goes to stderr).
    #[arg(long)]
    json: bool,
}

fn sanitize(text: &str) -> String {
    text.chars().map(|c| if c.is_ascii_alphanumeric() || c == '.' || c == '-' { c } else { '_' }).collect()
}

fn horizon(name: &str) -> HorizonClass {
    match name {
        "short" => HorizonClass::Short,
        "medium" => HorizonClass::Medium,
        _ => HorizonClass::Long,
    }
}

/// Stops between episodes on Ctrl-C (the run resumes later).
struct Interruptible(Arc<AtomicBool>);

impl Observer for Interruptible {
    fn should_stop(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// `lightplanner eval`.
pub fn run(mut args: EvalArgs) -> Result<ExitCode> {
    // The model's prompt profile, read from the registry once rather than per episode.
    args.examples = Some(super::run::Examples(super::run::examples_for(&args.model, args.examples)));
    let suite = Suite::load(&args.suite)?;
    let seeds: Vec<u64> = if args.seeds.is_empty() { (1..=args.trials).collect() } else { args.seeds.clone() };
    if seeds.is_empty() {
        bail!("--trials must be at least 1");
    }
    for name in &args.tasks {
        if !suite.tasks.iter().any(|t| t.name() == name) {
            bail!("--tasks: '{name}' is not in suite '{}'", suite.name);
        }
    }
    let tasks: Vec<&Task> = suite
        .tasks
        .iter()
        .filter(|t| args.tasks.is_empty() || args.tasks.iter().any(|n| n == t.name()))
        .filter(|t| args.horizon.as_deref().is_none_or(|h| t.horizon_class() == horizon(h)))
        .collect();
    if tasks.is_empty() {
        bail!("no task of suite '{}' passes --tasks / --horizon", suite.name);
    }
    let spec: ModelSpec = args.model.parse()?;
    let ablation = args.ablate.map(|a| format!("__no-{}", serde_json::to_value(a).unwrap().as_str().unwrap()));
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("eval").join(format!(
            "{}__{}{}",
            sanitize(&suite.name),
            sanitize(&args.model),
            ablation.unwrap_or_default()
        ))
    });
    let config = serde_json::json!({
        "suite": suite.name,
        "model": args.model,
        "seeds": seeds,
        "ablate": args.ablate,
        "examples": super::run::examples_for(&args.model, args.examples),
        "choose_max": args.local.choose_max(),
        "plan": args.plan == "on",
        "bank": args.bank.as_ref().map(|p| p.display().to_string()),
        "tasks": tasks.iter().map(|t| t.name()).collect::<Vec<_>>(),
        "robot": args.robot,
        "max_tokens": args.max_tokens,
        "weights": format!("{:?}", args.local.weights).to_lowercase(),
        "constrain": args.local.constrain,
        "draft": args.local.draft,
    });
    let out_dir = OutDir::open(&out, &config).map_err(anyhow::Error::msg)?;

    if matches!(spec, ModelSpec::Replay(_)) {
        bail!("eval runs every task afresh; a replay: trace holds one episode");
    }
    // Opened once: the oracle is made per task, everything else kept (a local model keeps its
    // prefix cache across episodes).
    let mut local = args.local.options();
    local.generate.max_tokens = args.max_tokens;
    let openai = lightplanner::model::openai::OpenAiOptions {
        max_tokens: u32::try_from(args.max_tokens).unwrap_or(u32::MAX),
        ..Default::default()
    };
    let mut replies = super::model::open(&spec, &OpenOptions { local, openai, ..OpenOptions::default() })?;

    let bank = args.bank.as_deref().map(super::model::open_bank).transpose()?;
    let stop = super::terminal::stop_on_ctrl_c("stopping after this episode; run the same command again to resume");

    let total = (tasks.len() * seeds.len()) as u64;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} episodes, {elapsed} elapsed, ETA {eta} {msg}")
            .expect("valid template"),
    );
    let mut episodes = Vec::new();
    let mut resumed = 0;
    'tasks: for task in &tasks {
        for &seed in &seeds {
            if let Some(done) = out_dir.finished(task.name(), seed) {
                episodes.push(done);
                resumed += 1;
                bar.inc(1);
                bar.reset_eta();
                continue;
            }
            if stop.load(Ordering::Relaxed) {
                break 'tasks;
            }
            bar.set_message(format!("{} seed {seed}", task.name()));
            let episode = run_episode(task, seed, &args, bank.as_ref(), &mut replies, &out_dir, &stop)?;
            if let Some(episode) = episode {
                out_dir.save(&episode).map_err(anyhow::Error::msg)?;
                episodes.push(episode);
            }
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    let complete = episodes.len() as u64 == total;
    let report = Report::new(&suite.name, &args.model, args.ablate, &seeds, &episodes);
    let summary = serde_json::json!({ "complete": complete, "out": out.display().to_string(), "report": report });
    lightplanner::eval::write_atomic(&out.join("summary.json"), &serde_json::to_vec_pretty(&summary)?)
        .map_err(anyhow::Error::msg)?;
    plot::sr_cr_bars(&report, &out.join("sr_cr.svg")).map_err(anyhow::Error::msg)?;
    plot::step_time(&report, &out.join("step_time.svg")).map_err(anyhow::Error::msg)?;
    let table = report.table();
    let note = format!(
        "{} of {total} episodes ({resumed} from an earlier run); results in {}{}",
        episodes.len(),
        out.display(),
        if complete { "" } else { " (incomplete: run the same command again to resume)" }
    );
    if args.json {
        eprint!("{table}");
        eprintln!("{note}");
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print!("{table}");
        println!("{note}");
    }
    Ok(if complete { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// One task at one seed; `None` when Ctrl-C stopped it midway (it reruns on resume).
fn run_episode(
    task: &Task,
    seed: u64,
    args: &EvalArgs,
    bank: Option<&Arc<lightplanner::examples::Bank>>,
    replies: &mut Source,
    out_dir: &OutDir,
    stop: &Arc<AtomicBool>,
) -> Result<Option<Episode>> {
    let robot = task.sim_robot(&args.robot, seed)?;
    let template = replies.template().clone();
    let mut model = replies.for_task(task, &robot)?;
    let mut options = RunOptions::defaults(task, template, seed, &args.robot);
    options.examples = super::run::examples_for(&args.model, args.examples);
    options.choose_max = args.local.choose_max();
    options.plan = args.plan == "on";
    options.bank = bank.cloned();
    options.constrain = args.local.constrain;
    if let Some(ablation) = args.ablate {
        ablation.apply(&mut options);
    }
    let trace_path = out_dir.trace(task.name(), seed);
    let trace = TraceWriter::create(&trace_path)?;
    let mut inner = Interruptible(stop.clone());
    let mut watched = EpisodeObserver::new(&robot, &mut inner);
    let summary = Planner::new(&robot, task, options, Some(trace))
        .run(model.as_mut(), &mut watched)
        .with_context(|| format!("task {} seed {seed}", task.name()))?;
    if summary.end == lightplanner::planner::EndReason::Stopped {
        return Ok(None);
    }
    Ok(Some(Episode::judge(task, seed, &summary, &watched)))
}
