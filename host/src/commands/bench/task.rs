//! `lightplanner bench task`: one task end to end as a user meets it. Each run is a fresh
//! `lightplanner run` process, timed from its start to its exit (at `taskFinish` or the step
//! budget), and its trace says where the time went: loading (everything outside the steps:
//! the model, the packs, the world), the wait for the first token (loading plus the first
//! prompt's prefill), and per step the prefill, the forced and sampled tokens, the decode and
//! the skill call. Runs go one after another, so the first shows a cold prefix store and the
//! next ones a warm one (`--prefix-cache off` among the `run` flags to compare).

use super::stats::median;
use anyhow::{Context, Result, bail};
use clap::Args;
use lightplanner::trace::{self, Event};
use serde_json::{Value, json};
use std::path::Path;
use std::process::{Command, ExitCode, Stdio};
use std::time::Instant;

/// Arguments of `bench task`.
#[derive(Debug, Args)]
pub struct TaskArgs {
    /// The task (default: an 8-action chain with a hidden block).
    #[arg(long, default_value = "hidden-block-to-bowl")]
    task: String,
    /// Robot profile.
    #[arg(long, default_value = "ur3-tabletop")]
    robot: String,
    /// The planner model, as `run --model` takes it.
    #[arg(long, default_value = "qwen2.5-coder-1.5b-instruct")]
    model: String,
    /// World seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Fresh processes, one after another.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
    runs: u32,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Further flags for each `run`, after `--` (`-- --prefix-cache off --threads 2`).
    #[arg(last = true)]
    run_flags: Vec<String>,
}

/// One step as the trace tells it.
#[derive(Debug, Default, serde::Serialize)]
struct StepTime {
    step: usize,
    skill: Option<String>,
    prefill_ms: f64,
    decode_ms: f64,
    forced: Option<usize>,
    sampled: Option<usize>,
    skill_ms: f64,
}

/// One run.
#[derive(Debug, serde::Serialize)]
struct RunTime {
    wall_s: f64,
    load_s: f64,
    first_token_s: f64,
    end: String,
    success: bool,
    steps: Vec<StepTime>,
}

fn read_run(trace_path: &Path, wall_s: f64) -> Result<RunTime> {
    let events = trace::read(trace_path)?;
    let mut steps: Vec<StepTime> = Vec::new();
    let (mut end, mut success) = (String::from("(no end event)"), false);
    for event in events {
        match event {
            Event::ModelOutput { step, prefill_ms, decode_ms, constraint, .. } => steps.push(StepTime {
                step,
                prefill_ms,
                decode_ms,
                forced: constraint.as_ref().map(|c| c.forced),
                sampled: constraint.as_ref().map(|c| c.sampled),
                ..StepTime::default()
            }),
            Event::Action { step, action, .. } => {
                if let Some(s) = steps.iter_mut().rfind(|s| s.step == step) {
                    s.skill = action.as_ref().map(|a| a.name.clone());
                }
            }
            Event::Outcome { step, times, .. } => {
                if let Some(s) = steps.iter_mut().rfind(|s| s.step == step) {
                    s.skill_ms = times.skill_ms;
                }
            }
            Event::End { summary } => {
                end = summary["end"].as_str().unwrap_or("?").to_string();
                success = summary["success"].as_bool().unwrap_or(false);
            }
            _ => {}
        }
    }
    let in_steps: f64 = steps.iter().map(|s| s.prefill_ms + s.decode_ms + s.skill_ms).sum::<f64>() / 1e3;
    let load_s = (wall_s - in_steps).max(0.0);
    let first_token_s = load_s + steps.first().map_or(0.0, |s| s.prefill_ms / 1e3);
    Ok(RunTime { wall_s, load_s, first_token_s, end, success, steps })
}

/// Run the benchmark.
pub fn run(args: TaskArgs) -> Result<ExitCode> {
    let exe = std::env::current_exe().context("the lightplanner binary")?;
    let dir = std::env::temp_dir().join(format!("lightplanner-bench-task-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let measured = measure(&args, &exe, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    let runs = measured?;
    report(&args, &runs)
}

/// `args.runs` fresh `run` processes, one after another, their traces in `dir`.
fn measure(args: &TaskArgs, exe: &Path, dir: &Path) -> Result<Vec<RunTime>> {
    let mut runs = Vec::new();
    for i in 1..=args.runs {
        let trace_path = dir.join(format!("run-{i}.jsonl"));
        let log = dir.join(format!("run-{i}.log"));
        let started = Instant::now();
        let status = Command::new(exe)
            .args(["run", "--robot", &args.robot, "--task", &args.task, "--model", &args.model, "--json"])
            .args(["--seed", &args.seed.to_string(), "--trace"])
            .arg(&trace_path)
            .args(&args.run_flags)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log)?)
            .status()
            .context("starting `lightplanner run`")?;
        let wall_s = started.elapsed().as_secs_f64();
        // Exit 1 is a run that ended without reaching its goal: still a measurement.
        if !matches!(status.code(), Some(0 | 1)) {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(5).collect();
            let tail: Vec<&str> = tail.into_iter().rev().collect();
            bail!("run {i}: `lightplanner run` failed ({status}):\n{}", tail.join("\n"));
        }
        let run = read_run(&trace_path, wall_s).with_context(|| format!("run {i}: its trace"))?;
        if !args.json {
            eprintln!(
                "run {i}: {:.2} s (load {:.2} s, first token after {:.2} s), {} steps, end {}, goal {}",
                run.wall_s,
                run.load_s,
                run.first_token_s,
                run.steps.len(),
                run.end,
                if run.success { "reached" } else { "not reached" }
            );
        }
        runs.push(run);
    }
    Ok(runs)
}

fn report(args: &TaskArgs, runs: &[RunTime]) -> Result<ExitCode> {
    let medians_of = |runs: &[RunTime]| {
        let of = |f: fn(&RunTime) -> f64| median(&runs.iter().map(f).collect::<Vec<_>>());
        json!({
            "wall_s": of(|r| r.wall_s),
            "load_s": of(|r| r.load_s),
            "first_token_s": of(|r| r.first_token_s),
        })
    };
    let medians = medians_of(runs);
    // The runs after the first: the first of a new build or an emptied store computes the
    // shared prefix, the others read it back (the figure the second run asks for).
    let warm = (runs.len() > 1).then(|| medians_of(&runs[1..]));
    if args.json {
        let report = json!({"task": args.task, "model": args.model, "seed": args.seed, "runs": runs,
            "median": medians, "median_after_first": warm});
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(ExitCode::SUCCESS);
    }
    let last = runs.last().expect("at least one run");
    println!("task {} with {} (seed {}), {} runs; the last run's steps:", args.task, args.model, args.seed, runs.len());
    println!("| step | skill | prefill s | forced | sampled | decode s | skill ms |");
    println!("|---|---|---|---|---|---|---|");
    for s in &last.steps {
        let count = |n: Option<usize>| n.map_or("-".to_string(), |n| n.to_string());
        println!(
            "| {} | {} | {:.2} | {} | {} | {:.2} | {:.1} |",
            s.step,
            s.skill.as_deref().unwrap_or("(none)"),
            s.prefill_ms / 1e3,
            count(s.forced),
            count(s.sampled),
            s.decode_ms / 1e3,
            s.skill_ms
        );
    }
    let num = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
    println!(
        "median over {} runs: {:.2} s from start to exit, load {:.2} s, first token after {:.2} s",
        runs.len(),
        num(&medians["wall_s"]),
        num(&medians["load_s"]),
        num(&medians["first_token_s"])
    );
    if let Some(warm) = warm {
        println!(
            "median of runs 2-{}: {:.2} s from start to exit, load {:.2} s, first token after {:.2} s",
            runs.len(),
            num(&warm["wall_s"]),
            num(&warm["load_s"]),
            num(&warm["first_token_s"])
        );
    }
    Ok(ExitCode::SUCCESS)
}
