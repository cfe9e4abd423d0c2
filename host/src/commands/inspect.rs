//! The commands that look at things without planning: `check` (schemas, packs, profiles),
//! `skills` (what the LLM sees), `call` (skill calls by hand), `tasks`, `oracle` (the reference
//! plans through the real skill path) and `render` (the camera picture).

use anyhow::{Context, Result, bail};
use clap::Args;
use lightplanner::capability::sim::SimBackend;
use lightplanner::catalog;
use lightplanner::oracle;
use lightplanner::robot::{Backing, Robot};
use lightplanner::task::{self, Task};
use lightplanner_sim::Detection;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `check`.
#[derive(Debug, Args)]
pub struct CheckArgs {
    /// What to check (default: the current folder).
    paths: Vec<PathBuf>,
    /// Rewrite skill schema files from what their component derives, then check. Review
    /// the diff: this is how a skill author updates the files after changing the code.
    #[arg(long)]
    bless: bool,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    json: bool,
}

/// Arguments of `skills`.
#[derive(Debug, Args)]
pub struct SkillsArgs {
    /// Robot profile: a built-in name (ur3-tabletop) or a path to a profile .toml.
    #[arg(long, default_value = "ur3-tabletop")]
    robot: String,
    /// Print JSON (the default output is already JSON; kept for uniformity).
    #[arg(long)]
    json: bool,
}

/// Arguments of `call`.
#[derive(Debug, Args)]
pub struct CallArgs {
    #[command(flatten)]
    world: super::WorldArgs,
    /// Print the final world state as JSON after the outcomes (simulator only).
    #[arg(long)]
    state: bool,
    /// SKILL 'ARGS-JSON' pairs.
    #[arg(required = true, num_args = 2.., value_names = ["SKILL", "ARGS_JSON"])]
    calls: Vec<String>,
    /// Also print a JSON summary line at the end.
    #[arg(long)]
    json: bool,
}

/// Arguments of `tasks`.
#[derive(Debug, Args)]
pub struct TasksArgs {
    /// Print a JSON array instead of a table.
    #[arg(long)]
    json: bool,
}

/// Arguments of `oracle`.
#[derive(Debug, Args)]
pub struct OracleArgs {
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
}

/// Arguments of `render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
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
}

/// `check`.
pub fn check(args: CheckArgs) -> Result<ExitCode> {
    let CheckArgs { paths, bless, json } = args;
    let paths = if paths.is_empty() { vec![PathBuf::from(".")] } else { paths };
    let report = lightplanner::check::check(&paths, bless);
    if json {
        let value = serde_json::json!({
            "ok": report.ok(),
            "checked": report.checked,
            "problems": report.problems,
            "blessed": report.blessed,
            "skipped": report.skipped,
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        for file in &report.blessed {
            eprintln!("blessed {file}");
        }
        for problem in &report.problems {
            println!("{problem}");
        }
        for file in &report.skipped {
            eprintln!("skipped {file}: not a task, scene, schema, pack or profile");
        }
        eprintln!(
            "checked {} files: {}",
            report.checked.len(),
            if report.ok() { "ok".to_string() } else { format!("{} problems", report.problems.len()) }
        );
    }
    Ok(if report.ok() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn load_robot(reference: &str, backing: Backing<'_>) -> Result<Robot> {
    Robot::open(reference, backing).with_context(|| format!("cannot load robot '{reference}'"))
}

/// `skills`.
pub fn skills(args: SkillsArgs) -> Result<ExitCode> {
    let robot = load_robot(&args.robot, Backing::default())?;
    println!("{}", serde_json::to_string_pretty(&robot.tools())?);
    Ok(ExitCode::SUCCESS)
}

/// `call`.
pub fn call(args: CallArgs) -> Result<ExitCode> {
    let CallArgs { world: super::WorldArgs { robot, scene, seed }, state, calls, json } = args;
    if !calls.len().is_multiple_of(2) {
        bail!("calls come in pairs: SKILL 'ARGS-JSON' (got {} values)", calls.len());
    }
    let mut parsed = Vec::new();
    for pair in calls.chunks(2) {
        let args: serde_json::Value = serde_json::from_str(&pair[1])
            .with_context(|| format!("the arguments of {} are not JSON: {}", pair[0], pair[1]))?;
        parsed.push((pair[0].clone(), args));
    }
    let robot = load_robot(&robot, Backing::Profile { scene: scene.as_deref(), seed })?;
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

/// `tasks`.
pub fn tasks(args: TasksArgs) -> Result<ExitCode> {
    let json = args.json;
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

/// `oracle`.
pub fn oracle(args: OracleArgs) -> Result<ExitCode> {
    let OracleArgs { tasks: references, seed, robot, json } = args;
    let robot = robot.as_str();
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
                run.steps.len(),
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

/// `render`.
pub fn render(args: RenderArgs) -> Result<ExitCode> {
    let RenderArgs { scene, task, seed, output, json } = args;
    let output = output.as_path();
    let scene = match (scene.as_deref(), task.as_deref()) {
        (_, Some(reference)) => Task::load(reference)?.scene,
        (Some(reference), None) => {
            let location = catalog::scene(reference).with_context(|| {
                format!(
                    "unknown scene '{reference}': not built in ({}) and not a file",
                    catalog::builtin_scenes().join(", ")
                )
            })?;
            lightplanner::capability::sim::load_scene(&location)?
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
