//! Subcommands: argument parsing (clap) and the human / JSON output of each. The work itself
//! lives in the library; this module only wires it to the terminal.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use lightplanner::capability::create_backend;
use lightplanner::capability::sim::SimBackend;
use lightplanner::dispatch::{self, Robot};
use lightplanner::manifest::RobotProfile;
use std::io::Write;
use std::path::PathBuf;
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
