//! `lightplanner bench constrain`: what constrained decoding changes, on real planning steps.
//! The same model plans the same tasks under each `--constrain` mode; for each mode it counts
//! unparseable replies, schema-invalid calls and boxes no detection returned (all three must
//! be 0 under `full`), and reports the mask time per sampled token (p50/p99) with its share
//! of decode time, and how many tokens the grammar forced rather than sampled.

use anyhow::{Result, bail};
use clap::Args;
use lightplanner::llm::LocalModel;
use lightplanner::llm::constrain::ConstraintStats;
use lightplanner::model::{Model, ModelError, Reply, Request};
use lightplanner::planner::grammar::Constrain;
use lightplanner::planner::references;
use lightplanner::planner::{Observer, Planner, RunOptions};
use lightplanner::task::{self, Task};
use lightplanner::trace::Event;
use serde::Serialize;
use std::process::ExitCode;

/// Arguments of `bench constrain`.
#[derive(Debug, Args)]
pub struct ConstrainArgs {
    /// A registry name or gguf:PATH.
    #[arg(long, default_value = "smollm2-135m-instruct")]
    model: String,
    #[command(flatten)]
    local: crate::commands::model::LocalArgs,
    /// The modes to compare, in order.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "off,full")]
    modes: Vec<Constrain>,
    /// Tasks: built-in names or task files (default: every shipped task in `tasks/`).
    #[arg(long, value_delimiter = ',')]
    tasks: Vec<String>,
    /// World seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Most tokens per reply.
    #[arg(long, default_value_t = 384)]
    max_tokens: usize,
    /// Most steps per episode (default: each task's horizon).
    #[arg(long)]
    max_steps: Option<usize>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// The figures of one mode.
#[derive(Debug, Default, Serialize)]
struct ModeReport {
    mode: String,
    episodes: usize,
    succeeded: usize,
    steps: usize,
    /// Replies the parser could not read.
    unparseable: usize,
    /// Calls that break their skill's schema (or name no skill).
    schema_invalid: usize,
    /// Calls with a box no detection returned.
    unsourced_box: usize,
    forced_tokens: usize,
    sampled_tokens: usize,
    mask_us_p50: f64,
    mask_us_p99: f64,
    mask_ms: f64,
    decode_ms: f64,
    /// Mask time over decode time.
    mask_share: f64,
}

/// The local model, keeping every reply's constraint statistics.
struct Recording<'a> {
    model: &'a mut LocalModel,
    stats: Vec<ConstraintStats>,
    decode_ms: f64,
}

impl Model for Recording<'_> {
    fn spec(&self) -> String {
        self.model.spec()
    }

    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        let reply = self.model.generate(request, on_token)?;
        self.stats.extend(reply.constraint.clone());
        self.decode_ms += reply.decode_ms;
        Ok(reply)
    }

    fn constrains(&self) -> bool {
        self.model.constrains()
    }

    fn reference_dialect(&self) -> bool {
        self.model.reference_dialect()
    }
}

/// Counts what went wrong in the actions.
#[derive(Default)]
struct Mistakes {
    unparseable: usize,
    schema_invalid: usize,
    unsourced_box: usize,
}

impl Observer for Mistakes {
    fn event(&mut self, event: &Event) {
        if let Event::Action { parse_error, violations, valid: false, .. } = event {
            if parse_error.is_some() {
                self.unparseable += 1;
            } else if violations.iter().any(references::is_reference_violation) {
                self.unsourced_box += 1;
            } else {
                self.schema_invalid += 1;
            }
        }
    }
}

/// Run `bench constrain`.
pub fn run(args: ConstrainArgs) -> Result<ExitCode> {
    if args.modes.is_empty() {
        bail!("--modes needs at least one of off, action, full");
    }
    let tasks: Vec<Task> = if args.tasks.is_empty() {
        task::builtin()?
    } else {
        args.tasks.iter().map(|t| Task::load(t)).collect::<Result<_, _>>()?
    };
    let mut model = crate::commands::model::open_local(&args.model, &args.local)?;
    model.options.max_tokens = args.max_tokens;
    let template = lightplanner::model::local::template_of(&model)?;
    let mut reports = Vec::new();
    for &mode in &args.modes {
        let mut report = ModeReport { mode: format!("{mode:?}").to_lowercase(), ..Default::default() };
        let mut recording = Recording { model: &mut model, stats: Vec::new(), decode_ms: 0.0 };
        let mut mistakes = Mistakes::default();
        for task in &tasks {
            let robot = task.sim_robot("ur3-tabletop", args.seed)?;
            let mut options = RunOptions::defaults(task, template.clone(), args.seed, "ur3-tabletop");
            options.constrain = mode;
            if let Some(steps) = args.max_steps {
                options.max_steps = steps;
            }
            let summary = Planner::new(&robot, task, options, None).run(&mut recording, &mut mistakes)?;
            eprintln!(
                "{:>6} {:28} {} in {} steps",
                report.mode,
                task.name(),
                if summary.success { "success" } else { "failed " },
                summary.steps
            );
            report.episodes += 1;
            report.succeeded += usize::from(summary.success);
            report.steps += summary.steps;
        }
        let mut mask_us: Vec<f64> = recording.stats.iter().flat_map(|s| s.mask_us.iter().copied()).collect();
        mask_us.sort_by(f64::total_cmp);
        report.unparseable = mistakes.unparseable;
        report.schema_invalid = mistakes.schema_invalid;
        report.unsourced_box = mistakes.unsourced_box;
        report.forced_tokens = recording.stats.iter().map(|s| s.forced).sum();
        report.sampled_tokens = recording.stats.iter().map(|s| s.sampled).sum();
        report.mask_us_p50 = super::stats::percentile(&mask_us, 0.5);
        report.mask_us_p99 = super::stats::percentile(&mask_us, 0.99);
        report.mask_ms = mask_us.iter().fold(0.0, |a, b| a + b) / 1e3;
        report.decode_ms = recording.decode_ms;
        report.mask_share = report.mask_ms / recording.decode_ms.max(1e-9);
        reports.push(report);
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({"model": args.model, "seed": args.seed, "modes": reports})
            )?
        );
        return Ok(ExitCode::SUCCESS);
    }
    println!("model {}, {} tasks, seed {}", args.model, tasks.len(), args.seed);
    println!(
        "mode     success  steps  unparseable  schema-invalid  unsourced-box  forced  sampled  mask p50 us  mask p99 us  mask/decode"
    );
    for r in &reports {
        println!(
            "{:8} {:>3}/{:<3}  {:5}  {:11}  {:14}  {:13}  {:6}  {:7}  {:11.0}  {:11.0}  {:10.1}%",
            r.mode,
            r.succeeded,
            r.episodes,
            r.steps,
            r.unparseable,
            r.schema_invalid,
            r.unsourced_box,
            r.forced_tokens,
            r.sampled_tokens,
            r.mask_us_p50,
            r.mask_us_p99,
            r.mask_share * 100.0
        );
    }
    Ok(ExitCode::SUCCESS)
}
