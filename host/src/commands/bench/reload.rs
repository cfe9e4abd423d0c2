//! `lightplanner bench reload`: live pack reload under load — how long a swap takes with a
//! warm compile cache, and whether a task loop running through N swaps loses or fails a step.
//!
//! A copy of the robot's profile and packs goes to a temporary folder. One thread runs the
//! scripted planner on a shipped task again and again, taking the current packs between steps
//! the way `serve` does; the main thread rewrites the pack's version N times, each time
//! polling the registry until the new version is in (the swap latency: noticing the change,
//! loading and checking the pack). At the end: swaps, latency p50/p90/max, runs, steps, failed
//! steps, actions without an outcome, and the pack versions the runs' actions were served by.

use super::stats::percentile;
use anyhow::{Context, Result, bail};
use clap::Args;
use lightplanner::Robot;
use lightplanner::catalog::Location;
use lightplanner::model::chat::ChatTemplate;
use lightplanner::model::scripted::ScriptedModel;
use lightplanner::oracle::SimTruth;
use lightplanner::planner::{Observer, Planner, RunOptions};
use lightplanner::serve::packs::PackRegistry;
use lightplanner::task::Task;
use lightplanner::trace::Event;
use std::collections::BTreeSet;
use std::path::Path;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Arguments of `bench reload`.
#[derive(Debug, Args)]
pub struct ReloadArgs {
    /// How many swaps.
    #[arg(long, default_value_t = 100)]
    swaps: usize,
    /// The task the loop runs (scripted).
    #[arg(long, default_value = "sort-by-size")]
    task: String,
    /// Print the figures as JSON.
    #[arg(long)]
    json: bool,
}

/// What the task loop saw.
#[derive(Default)]
struct Tally {
    runs: usize,
    unsuccessful: usize,
    steps: usize,
    failed_steps: usize,
    actions: usize,
    outcomes: usize,
    versions: BTreeSet<String>,
}

struct Follower<'a> {
    registry: &'a PackRegistry,
    generation: u64,
    tally: &'a Mutex<Tally>,
}

impl Observer for Follower<'_> {
    fn event(&mut self, event: &Event) {
        let mut t = self.tally.lock().unwrap();
        match event {
            Event::Action { valid: true, pack, .. } => {
                t.actions += 1;
                if let Some(p) = pack {
                    t.versions.insert(p.version.clone());
                }
            }
            Event::Outcome { executed: true, outcome, .. } => {
                t.outcomes += 1;
                if !outcome.is_success() {
                    t.failed_steps += 1;
                }
            }
            _ => {}
        }
    }

    fn before_step(&mut self, robot: &Robot) {
        self.registry.refresh(robot, &mut self.generation);
    }
}

fn copy_dir(from: &Path, to: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(to)?;
    for entry in std::fs::read_dir(from)?.flatten() {
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &target)?;
        } else {
            std::fs::copy(entry.path(), target)?;
        }
    }
    Ok(())
}

/// Run the bench from a checkout (it copies robots/ur3-tabletop.toml, plugins/tabletop and
/// schemas/).
pub fn run(args: ReloadArgs) -> Result<ExitCode> {
    if args.swaps == 0 {
        bail!("--swaps must be at least 1");
    }
    let dir = tempfile_dir()?;
    let root = Path::new(".");
    std::fs::create_dir_all(dir.join("robots"))?;
    std::fs::copy(root.join("robots/ur3-tabletop.toml"), dir.join("robots/ur3-tabletop.toml"))
        .context("robots/ur3-tabletop.toml: run from a checkout")?;
    copy_dir(&root.join("schemas"), &dir.join("schemas"))?;
    std::fs::create_dir_all(dir.join("plugins/tabletop"))?;
    let manifest = dir.join("plugins/tabletop/pack.toml");
    std::fs::copy(root.join("plugins/tabletop/pack.toml"), &manifest)?;
    let original = std::fs::read_to_string(&manifest)?;
    let registry = Arc::new(PackRegistry::load(&Location::Disk(dir.join("robots/ur3-tabletop.toml")))?);
    let task = Task::load(&args.task)?;

    let tally = Mutex::new(Tally::default());
    let done = AtomicBool::new(false);
    let mut latencies = Vec::new();
    /// Ends the task loop however the swapping side leaves the scope.
    struct Done<'a>(&'a AtomicBool);
    impl Drop for Done<'_> {
        fn drop(&mut self) {
            self.0.store(true, Ordering::Release);
        }
    }
    std::thread::scope(|scope| -> Result<()> {
        let _done = Done(&done);
        scope.spawn(|| {
            while !done.load(Ordering::Acquire) {
                let (generation, packs) = registry.current();
                let Ok(backend) = lightplanner::capability::sim::SimBackend::new(&task.scene, 0) else {
                    tally.lock().unwrap().unsuccessful += 1;
                    return;
                };
                let robot = Robot::with_packs(registry.profile(), registry.location.clone(), packs, Box::new(backend));
                let options = RunOptions::defaults(&task, ChatTemplate::chatml(), 0, "ur3-tabletop");
                let mut model = ScriptedModel::new(&task, Box::new(SimTruth(&robot)));
                let mut follower = Follower { registry: &registry, generation, tally: &tally };
                let summary = Planner::new(&robot, &task, options, None).run(&mut model, &mut follower);
                let mut t = tally.lock().unwrap();
                t.runs += 1;
                match summary {
                    Ok(s) => {
                        t.steps += s.steps;
                        t.unsuccessful += usize::from(!s.success);
                    }
                    Err(_) => t.unsuccessful += 1,
                }
            }
        });
        for i in 1..=args.swaps {
            // A distinct size as well as time: the watcher compares both.
            let version = format!("0.1.{i}");
            std::fs::write(
                &manifest,
                original.replacen("version = \"0.1.0\"", &format!("version = \"{version}\""), 1),
            )?;
            let started = Instant::now();
            while registry.poll() == 0 {
                if started.elapsed() > Duration::from_secs(10) {
                    bail!("swap {i} did not happen within 10 s: {}", registry.list()["log"]);
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            latencies.push(started.elapsed().as_secs_f64() * 1e3);
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(())
    })?;
    let _ = std::fs::remove_dir_all(&dir);
    let t = tally.into_inner().unwrap();
    let lost = t.actions - t.outcomes;
    let (p50, p90, max) = (percentile(&latencies, 0.5), percentile(&latencies, 0.9), percentile(&latencies, 1.0));
    let figures = serde_json::json!({
        "swaps": latencies.len(), "swap_ms_p50": p50, "swap_ms_p90": p90, "swap_ms_max": max,
        "runs": t.runs, "unsuccessful_runs": t.unsuccessful, "steps": t.steps, "failed_steps": t.failed_steps,
        "actions_without_outcome": lost, "versions_served": t.versions.len(),
    });
    if args.json {
        println!("{figures}");
    } else {
        println!(
            "{} swaps: {p50:.1} ms p50, {p90:.1} ms p90, {max:.1} ms max (change noticed, pack loaded and checked)",
            latencies.len()
        );
        println!(
            "task loop ({}): {} runs, {} steps, {} failed steps, {} unsuccessful runs, {lost} actions without an \
             outcome; its actions ran on {} pack versions",
            args.task,
            t.runs,
            t.steps,
            t.failed_steps,
            t.unsuccessful,
            t.versions.len()
        );
    }
    let clean = t.runs > 0 && t.failed_steps == 0 && t.unsuccessful == 0 && lost == 0;
    Ok(if clean { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn tempfile_dir() -> Result<std::path::PathBuf> {
    let dir = std::env::temp_dir().join(format!("lightplanner-bench-reload-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}
