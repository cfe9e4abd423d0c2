//! Subcommands: argument parsing (clap) and the human / JSON output of each. The work itself
//! lives in the library; this module only wires it to the terminal.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use lightplanner::capability::create_backend;
use lightplanner::capability::sim::{self, SimBackend};
use lightplanner::dispatch::{self, Robot};
use lightplanner::manifest::RobotProfile;
use lightplanner::oracle;
use lightplanner::task::{self, Task};
use lightplanner_sim::Detection;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Plan and run robot manipulation tasks with a lightweight local LLM calling sandboxed WASM
/// skills. Every generated action is checked against its skill's JSON Schema before anything
/// moves.
#[derive(Debug, Parser)]
#[command(name = "lightplanner", version, about, long_about = None)]
pub struct Cli {
    /// More log output on stderr (-v info, -vv debug). `LIGHTPLANNER_LOG` overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Check schemas, packs and robot profiles; exit 1 with `file: field: reason` lines when
    /// something is wrong. Run it in your CI.
    ///
    /// Each PATH is a repository (or a folder with schemas/, plugins/, robots/), a pack folder
    /// or pack.toml, a robot profile .toml, or a .json schema. Checks: every JSON Schema valid
    /// against the 2020-12 meta-schema; every skill schema a valid function object; every
    /// pack's manifest, component exports and schema files consistent, and the schemas the
    /// component derives from its code equal to the files; every profile granting what its
    /// packs import.
    Check {
        /// What to check (default: the current folder).
        paths: Vec<PathBuf>,
        /// Rewrite skill schema files from what their component derives, then check. Review
        /// the diff: this is how a skill author updates the files after changing the code.
        #[arg(long)]
        bless: bool,
        /// Print the report as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Print the function list the LLM sees for a robot (JSON array, OpenAI tools format).
    Skills {
        /// Robot profile: a built-in name (ur3-tabletop) or a path to a profile .toml.
        #[arg(long, default_value = "ur3-tabletop")]
        robot: String,
        /// Print JSON (the default output is already JSON; kept for uniformity).
        #[arg(long)]
        json: bool,
    },
    /// Run skill calls in order against one world; print one outcome JSON per line.
    ///
    /// Exit 0 when every call succeeds, 1 when one failed (invalid arguments included), 2 for
    /// usage errors (unknown robot or skill, arguments that are not JSON).
    ///
    /// Example: lightplanner call --robot ur3-tabletop 2dDetection '{"object": "block"}'
    Call {
        /// Robot profile: a built-in name or a path.
        #[arg(long, default_value = "ur3-tabletop")]
        robot: String,
        /// Scene for the simulator: a built-in name (blocks-basic) or a path to a scene file.
        /// Default: the profile's scene.
        #[arg(long)]
        scene: Option<String>,
        /// Trial seed of the world: placement jitter and perception noise (0: none).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print the final world state as JSON after the outcomes (simulator only).
        #[arg(long)]
        state: bool,
        /// SKILL 'ARGS-JSON' pairs.
        #[arg(required = true, num_args = 2.., value_names = ["SKILL", "ARGS_JSON"])]
        calls: Vec<String>,
        /// Also print a JSON summary line at the end.
        #[arg(long)]
        json: bool,
    },
    /// List the shipped tasks: name, category, action-chain length (horizon class), scene
    /// and instruction.
    Tasks {
        /// Print a JSON array instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Run the scripted oracle: execute each task's reference plan through the real skill
    /// path (detect, then act on the detected box, re-detecting when a detection missed) and
    /// check the goal on the final state.
    ///
    /// Exit 0 when every task succeeds, 1 when one does not, 2 for usage errors (unknown or
    /// broken task file, robot that does not load).
    ///
    /// Example: lightplanner oracle stack-red-on-blue --seed 3
    Oracle {
        /// Tasks: built-in names or paths to task files (default: every shipped task).
        tasks: Vec<String>,
        /// Trial seed: placement jitter and perception noise (0: none).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Robot profile: a built-in name or a path (must use the simulator).
        #[arg(long, default_value = "ur3-tabletop")]
        robot: String,
        /// Print one JSON object per task (every call and outcome, the goal checks).
        #[arg(long)]
        json: bool,
    },
    /// Plan and carry out a task: the LightPlanner loop. Streams the reasoning and each action
    /// with its outcome; in the simulator the goal checker decides success. Exit 0 when the
    /// goal is met, 1 when not.
    ///
    /// Example: lightplanner run --task-file tasks/stack-red-on-blue.json --model scripted
    Run(Box<crate::run_cmd::RunArgs>),
    /// Re-execute a trace's actions in a fresh simulator and report whether every outcome is
    /// the same (exit 0) or not (exit 1).
    Replay(crate::run_cmd::ReplayArgs),
    /// Benchmarks that print figures: `bench llm` (local model speed and prefix-cache latency),
    /// `bench constrain` (invalid actions and mask cost with and without the step grammar).
    #[command(subcommand)]
    Bench(crate::bench_cmd::BenchCommand),
    /// Local models: pull one into the cache, list what is registered and cached.
    #[command(subcommand)]
    Model(crate::model_cmd::ModelCommand),
    /// Benchmark a planner: run a suite (30 tasks x 3 seeds for lightplan-sim) with one model,
    /// judge each episode from the simulator's event log, print SR / CR by category and
    /// horizon (the paper's Table II) and write traces, summary.json and SVG plots under
    /// --out. Running the same command again resumes an interrupted run.
    ///
    /// Example: lightplanner eval --suite lightplan-sim --model scripted
    Eval(Box<crate::eval_cmd::EvalArgs>),
    /// A long-running host for one robot with an HTTP JSON API: submit tasks, stream their
    /// reasoning tokens, actions and outcomes as server-sent events, read status and traces,
    /// list packs and skills, stop the running task. Loopback unless --token is given.
    ///
    /// Example: lightplanner serve --robot ur3-tabletop --model scripted
    Serve(Box<crate::serve_cmd::ServeArgs>),
    /// The packs of a running `serve`: list (versions kept, reload log), use NAME@VERSION,
    /// rollback NAME. A changed pack on disk is reloaded by the server between steps.
    ///
    /// Example: lightplanner packs rollback push
    Packs(crate::pack_cmd::PacksArgs),
    /// Build skill packs written in C, Python or JavaScript (or Rust outside this workspace)
    /// into the component their pack.toml names, from the `[build]` section. Needs each
    /// language's pinned toolchain (`bash sdk/toolchains.sh`); the built-in Rust packs build
    /// with cargo and need nothing here.
    ///
    /// Example: lightplanner build plugins/push
    Build(crate::pack_cmd::BuildArgs),
    /// Run the conformance suite on skill packs, whatever their language: consistency (the
    /// rules of `check`), the behaviour cases of each pack's conformance.json in the
    /// simulator, schema-breaking calls refused before entering the component, and a fuel
    /// fault contained. Exit 1 when a check fails.
    ///
    /// Example: lightplanner conformance plugins/push
    Conformance(crate::pack_cmd::ConformanceArgs),
    /// Pin a pack: write the sha256 of its component and schema files into its pack.toml
    /// `[pins]`; from then on a changed component or tool description refuses the load until
    /// it is reviewed and re-pinned. `check --bless` re-pins the packs it rewrites.
    ///
    /// Example: lightplanner pin plugins/push --no-component
    Pin(crate::pack_cmd::PinArgs),
    /// Scaffold something new: `new skill --lang rust|c|python|js NAME` writes a pack
    /// (manifest, schema, code, build line) that builds and passes `check` unchanged.
    #[command(subcommand)]
    New(crate::pack_cmd::NewCommand),
    /// Draw the camera image of a scene: the objects, and the box and label of every
    /// detection of every object at that seed (noisy for seeds other than 0).
    ///
    /// Example: lightplanner render --scene kitchen-drawer -o kitchen.png
    Render {
        /// Scene: a built-in name (blocks-basic) or a path to a scene file.
        #[arg(long, conflicts_with = "task", required_unless_present = "task")]
        scene: Option<String>,
        /// Task whose scene to draw: a built-in name or a path to a task file.
        #[arg(long, alias = "task-file")]
        task: Option<String>,
        /// Trial seed: placement jitter and perception noise (0: none).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Where to write the PNG.
        #[arg(short, long)]
        output: PathBuf,
        /// Print the detections drawn as a JSON array on stdout.
        #[arg(long)]
        json: bool,
    },
}

/// Log to stderr; `-v` raises the level, `LIGHTPLANNER_LOG` (an env-filter) overrides.
pub fn init_tracing(verbose: u8) {
    let default = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_env("LIGHTPLANNER_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_target(false).init();
}

/// Run the parsed command; `Err` is a usage error (exit 2).
pub fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Check { paths, bless, json } => check(paths, bless, json),
        Command::Skills { robot, json: _ } => skills(&robot),
        Command::Call { robot, scene, seed, state, calls, json } => {
            call(&robot, World { scene: scene.as_deref(), seed }, &calls, state, json)
        }
        Command::Tasks { json } => tasks(json),
        Command::Oracle { tasks, seed, robot, json } => oracle(&tasks, seed, &robot, json),
        Command::Run(args) => crate::run_cmd::run(*args),
        Command::Replay(args) => crate::run_cmd::replay(args),
        Command::Model(command) => crate::model_cmd::run(command),
        Command::Bench(command) => crate::bench_cmd::run(command),
        Command::Eval(args) => crate::eval_cmd::run(*args),
        Command::Build(args) => crate::pack_cmd::build(args),
        Command::Serve(args) => crate::serve_cmd::run(*args),
        Command::New(command) => crate::pack_cmd::new(command),
        Command::Conformance(args) => crate::pack_cmd::conformance(args),
        Command::Pin(args) => crate::pack_cmd::pin(args),
        Command::Packs(args) => crate::pack_cmd::packs(args),
        Command::Render { scene, task, seed, output, json } => {
            render(scene.as_deref(), task.as_deref(), seed, &output, json)
        }
    }
}

fn check(paths: Vec<PathBuf>, bless: bool, json: bool) -> Result<ExitCode> {
    let paths = if paths.is_empty() { vec![PathBuf::from(".")] } else { paths };
    let report = lightplanner::check::check(&paths, bless);
    if json {
        let value = serde_json::json!({
            "ok": report.ok(),
            "checked": report.checked,
            "problems": report.problems,
            "blessed": report.blessed,
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        for file in &report.blessed {
            eprintln!("blessed {file}");
        }
        for problem in &report.problems {
            println!("{problem}");
        }
        eprintln!(
            "checked {} files: {}",
            report.checked.len(),
            if report.ok() { "ok".to_string() } else { format!("{} problems", report.problems.len()) }
        );
    }
    Ok(if report.ok() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// Which world a command runs in.
#[derive(Debug, Clone, Copy, Default)]
struct World<'a> {
    scene: Option<&'a str>,
    seed: u64,
}

fn load_robot(reference: &str, world: World<'_>) -> Result<Robot> {
    let location = dispatch::resolve_robot(reference)?;
    let profile = RobotProfile::load(&location)?;
    let backend = create_backend(&profile, world.scene, world.seed).map_err(anyhow::Error::msg)?;
    Robot::load(&location, backend).with_context(|| format!("cannot load robot '{reference}'"))
}

fn skills(robot: &str) -> Result<ExitCode> {
    let robot = load_robot(robot, World::default())?;
    println!("{}", serde_json::to_string_pretty(&robot.tools())?);
    Ok(ExitCode::SUCCESS)
}

fn call(robot: &str, world: World<'_>, calls: &[String], state: bool, json: bool) -> Result<ExitCode> {
    if !calls.len().is_multiple_of(2) {
        bail!("calls come in pairs: SKILL 'ARGS-JSON' (got {} values)", calls.len());
    }
    let mut parsed = Vec::new();
    for pair in calls.chunks(2) {
        let args: serde_json::Value = serde_json::from_str(&pair[1])
            .with_context(|| format!("the arguments of {} are not JSON: {}", pair[0], pair[1]))?;
        parsed.push((pair[0].clone(), args));
    }
    let robot = load_robot(robot, world)?;
    for (skill, _) in &parsed {
        if robot.pack_of(skill).is_none() {
            bail!(
                "robot '{}' has no skill named '{skill}' (it has: {})",
                robot.profile.name,
                robot.skill_names().join(", ")
            );
        }
    }
    let mut stdout = std::io::stdout().lock();
    let mut failed = 0;
    for (skill, args) in &parsed {
        let outcome = robot.call(skill, args)?;
        if !outcome.is_success() {
            failed += 1;
        }
        writeln!(stdout, "{}", serde_json::to_string(&outcome)?)?;
        stdout.flush()?;
    }
    if state {
        let snapshot = robot
            .with_backend(|b| {
                b.as_any_mut().downcast_mut::<SimBackend>().map(|s| serde_json::to_value(s.world.state()))
            })?
            .context("--state needs the simulator backend")??;
        writeln!(stdout, "{}", serde_json::json!({ "state": snapshot }))?;
    }
    if json {
        writeln!(stdout, "{}", serde_json::json!({"calls": parsed.len(), "failed": failed}))?;
    }
    Ok(if failed == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn tasks(json: bool) -> Result<ExitCode> {
    let tasks = task::builtin()?;
    if json {
        let rows: Vec<serde_json::Value> = tasks
            .iter()
            .map(|t| {
                serde_json::json!({
                    "name": t.name(),
                    "category": t.spec.category,
                    "length": t.length(),
                    "class": t.horizon_class(),
                    "horizon": t.spec.horizon,
                    "scene": t.spec.scene,
                    "skills": t.skills(),
                    "instruction": t.spec.instruction,
                })
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(ExitCode::SUCCESS);
    }
    let width = tasks.iter().map(|t| t.name().len()).max().unwrap_or(4).max(4);
    println!("{:width$}  {:8} {:>3} {:7} {:15} INSTRUCTION", "NAME", "CATEGORY", "LEN", "CLASS", "SCENE");
    for t in &tasks {
        let category = serde_json::to_value(t.spec.category)?;
        let class = serde_json::to_value(t.horizon_class())?;
        println!(
            "{:width$}  {:8} {:>3} {:7} {:15} {}",
            t.name(),
            category.as_str().unwrap_or_default(),
            t.length(),
            class.as_str().unwrap_or_default(),
            t.spec.scene,
            t.spec.instruction
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn oracle(references: &[String], seed: u64, robot: &str, json: bool) -> Result<ExitCode> {
    let tasks = if references.is_empty() {
        task::builtin()?
    } else {
        references.iter().map(|r| Task::load(r)).collect::<Result<Vec<_>, _>>()?
    };
    let mut stdout = std::io::stdout().lock();
    let mut failures = 0;
    for task in &tasks {
        let run = oracle::solve(task, seed, robot).with_context(|| format!("task '{}'", task.name()))?;
        if !run.success() {
            failures += 1;
        }
        if json {
            let mut value = serde_json::to_value(&run)?;
            value["success"] = run.success().into();
            writeln!(stdout, "{}", serde_json::to_string(&value)?)?;
        } else {
            writeln!(
                stdout,
                "{} {:28} seed {seed}: {} calls for {} plan steps ({} re-detections), goal {}/{}",
                if run.success() { "ok  " } else { "FAIL" },
                task.name(),
                run.turns.len(),
                task.spec.plan.len(),
                run.redetections,
                run.goal.checks.iter().filter(|c| c.holds).count(),
                run.goal.checks.len(),
            )?;
            if let Some(stuck) = &run.stuck {
                writeln!(stdout, "     stopped at {stuck}")?;
            }
            for check in run.goal.failed() {
                writeln!(stdout, "     not {}: {}", check.predicate, check.reason)?;
            }
        }
        stdout.flush()?;
    }
    if !json {
        eprintln!("{} of {} tasks solved at seed {seed}", tasks.len() - failures, tasks.len());
    }
    Ok(if failures == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn render(scene: Option<&str>, task: Option<&str>, seed: u64, output: &Path, json: bool) -> Result<ExitCode> {
    let scene = match (scene, task) {
        (_, Some(reference)) => Task::load(reference)?.scene,
        (Some(reference), None) => {
            let location = sim::scene_location(reference).with_context(|| {
                format!(
                    "unknown scene '{reference}': not built in ({}) and not a file",
                    sim::builtin_scenes().join(", ")
                )
            })?;
            sim::load_scene(&location).map_err(anyhow::Error::msg)?
        }
        (None, None) => bail!("give --scene or --task"),
    };
    let mut world = lightplanner_sim::World::new(&scene, seed).with_context(|| format!("scene '{}'", scene.name))?;
    let detections = scene_detections(&mut world, &scene);
    let png = world.render_png(&detections);
    std::fs::write(output, png).with_context(|| format!("cannot write {}", output.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&detections)?);
    }
    eprintln!("wrote {} ({} detections, scene '{}', seed {seed})", output.display(), detections.len(), scene.name);
    Ok(ExitCode::SUCCESS)
}

/// What the camera finds when asked for every object by name, once each: the noise a planner
/// meets at this seed (misses, jitter, false positives) included. Duplicates are dropped.
fn scene_detections(world: &mut lightplanner_sim::World, scene: &lightplanner_sim::Scene) -> Vec<Detection> {
    let mut out: Vec<Detection> = Vec::new();
    let mut asked: Vec<&str> = Vec::new();
    for object in &scene.objects {
        if asked.contains(&object.name.as_str()) {
            continue;
        }
        asked.push(&object.name);
        for d in world.detect(&object.name) {
            if !out.iter().any(|o| o.label == d.label && o.bbox == d.bbox) {
                out.push(d);
            }
        }
    }
    out
}

/// A flag the first Ctrl-C sets (after printing `message`) so a long command can stop at its
/// next safe point; a second Ctrl-C quits at once.
pub fn stop_on_ctrl_c(message: &'static str) -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\n{message}");
    });
    stop
}
