//! The command line: the clap tree of every subcommand, one file per subcommand holding its
//! arguments and its printing (the way wasmtime's `src/commands/` does it). The work itself
//! lives in the library; these files only wire it to the terminal. `anyhow` is used here and
//! nowhere in the library.

mod bench;
mod eval;
mod finetune;
mod generate;
mod inspect;
mod mcp;
mod model;
mod pack;
mod run;
mod serve;
mod serve_llm;
mod terminal;

use anyhow::Result;
use clap::{Parser, Subcommand};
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

/// The robot a command drives and the simulated world it is in (`call`, `mcp`).
#[derive(Debug, clap::Args)]
pub struct WorldArgs {
    /// Robot profile: a built-in name or a path.
    #[arg(long, default_value = "ur3-tabletop")]
    pub robot: String,
    /// Scene for the simulator: a built-in name (blocks-basic) or a path to a scene file.
    /// Default: the profile's scene.
    #[arg(long)]
    pub scene: Option<String>,
    /// Trial seed of the world: placement jitter and perception noise (0: none).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Check schemas, packs, robot profiles, tasks and scenes; exit 1 with `file: field:
    /// reason` lines when something is wrong. Run it in your CI.
    ///
    /// Each PATH is a repository (or a folder with schemas/, plugins/, robots/, tasks/), a pack
    /// folder or pack.toml, a robot profile .toml, a folder of task and scene files, or a .json
    /// file (a task, a scene or a schema). Checks: every JSON Schema valid against the 2020-12
    /// meta-schema; every skill schema a valid function object; every pack's manifest,
    /// component exports and schema files consistent, its paths inside the pack or its
    /// catalog, and the schemas the component derives from its code equal to the files; every
    /// profile within its bounds and granting what its packs import; every task and scene
    /// against its schema and the simulator's rules (objects that exist, each acted-on object
    /// detected first, the plan's end).
    Check(inspect::CheckArgs),
    /// Print the function list the LLM sees for a robot (JSON array, OpenAI tools format).
    Skills(inspect::SkillsArgs),
    /// Run skill calls in order against one world; print one outcome JSON per line.
    ///
    /// Exit 0 when every call succeeds, 1 when one failed (invalid arguments included), 2 for
    /// usage errors (unknown robot or skill, arguments that are not JSON).
    ///
    /// Example: lightplanner call --robot ur3-tabletop 2dDetection '{"object": "block"}'
    Call(inspect::CallArgs),
    /// List the shipped tasks: name, category, action-chain length (horizon class), scene
    /// and instruction.
    Tasks(inspect::TasksArgs),
    /// Run the scripted oracle: execute each task's reference plan through the real skill
    /// path (detect, then act on the detected box, re-detecting when a detection missed) and
    /// check the goal on the final state.
    ///
    /// Exit 0 when every task succeeds, 1 when one does not, 2 for usage errors (unknown or
    /// broken task file, robot that does not load).
    ///
    /// Example: lightplanner oracle stack-red-on-blue --seed 3
    Oracle(inspect::OracleArgs),
    /// Plan and carry out a task: the LightPlanner loop. Streams the reasoning and each action
    /// with its outcome; in the simulator the goal checker decides success. Exit 0 when the
    /// goal is met, 1 when not.
    ///
    /// Example: lightplanner run --task-file tasks/stack-red-on-blue.json --model scripted
    Run(Box<run::RunArgs>),
    /// Re-execute a trace's actions in a fresh simulator and report whether every outcome is
    /// the same (exit 0) or not (exit 1).
    Replay(run::ReplayArgs),
    /// Benchmarks that print figures: `bench llm` (local model speed and prefix-cache latency),
    /// `bench constrain` (invalid actions and mask cost with and without the step grammar).
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Generate tasks over random scenes from templates (simple and dynamic: largest,
    /// leftmost, n-th from a side, nearest, on top, hidden, conditional), each proven by the
    /// oracle; never a shipped task, never an action order of the unseen split.
    ///
    /// Example: lightplanner generate-tasks --count 24 --out my-tasks
    GenerateTasks(generate::GenerateArgs),
    /// The bank of worked examples the planner retrieves per task: `bank build`.
    #[command(subcommand)]
    Bank(generate::BankCommand),
    /// Write a training set for fine-tuning a planner on your robot's skills: generated tasks
    /// (never the shipped suites) solved by the oracle through the planner, one sample per
    /// planning step in the exact chat the planner renders, as JSONL in the OpenAI fine-tuning
    /// shape. A share of the episodes meets an injected fault, so the samples after it teach
    /// recovery. Deterministic per seed.
    ///
    /// Example: lightplanner dataset --robot ur3-tabletop --episodes 200 --out data/train.jsonl
    Dataset(generate::DatasetArgs),
    /// Fine-tune a planner: LoRA on a local GGUF base with the samples of `dataset` (loss on
    /// the replies only, a held-out share, checkpoints to resume), then the adapters merged
    /// and the model written into the model cache and registered, so `--model NAME` runs it.
    ///
    /// Example: lightplanner finetune --model smollm2-135m-instruct --data data/train.jsonl --out smollm2-planner
    Finetune(Box<finetune::FinetuneArgs>),
    /// Local models: pull one into the cache, list what is registered and cached.
    #[command(subcommand)]
    Model(model::ModelCommand),
    /// Benchmark a planner: run a suite (30 tasks x 3 seeds for lightplan-sim) with one model,
    /// judge each episode from the simulator's event log, print SR / CR by category and
    /// horizon (the paper's Table II) and write traces, summary.json and SVG plots under
    /// --out. Running the same command again resumes an interrupted run.
    ///
    /// Example: lightplanner eval --suite lightplan-sim --model scripted
    Eval(Box<eval::EvalArgs>),
    /// A long-running host for one robot with an HTTP JSON API: submit tasks, stream their
    /// reasoning tokens, actions and outcomes as server-sent events, read status and traces,
    /// list packs and skills, stop the running task. Loopback unless --token is given.
    ///
    /// Example: lightplanner serve --robot ur3-tabletop --model scripted
    Serve(Box<serve::ServeArgs>),
    /// A local model behind OpenAI's chat-completions API (`POST /v1/chat/completions`, `GET
    /// /v1/models`), streamed or whole, for the official clients and agent frameworks. A
    /// request with tools is decoded under a grammar built from them: `tool_calls[].function.
    /// arguments` always parses and matches its tool's schema. Loopback unless --token is given.
    ///
    /// Example: lightplanner serve-llm --model smollm2-135m-instruct --addr 127.0.0.1:8081
    ServeLlm(Box<serve_llm::ServeLlmArgs>),
    /// A robot's skills as Model Context Protocol tools, for MCP clients (IDEs, desktop
    /// assistants, agent frameworks): over stdio (the default) or streamable HTTP at
    /// http://ADDR/mcp. Each skill's JSON Schema is its tool's inputSchema; every call is
    /// checked as a planner's is (schema, detected boxes, grants, the safety envelope) and
    /// calls run one at a time. The camera picture and the simulated world are resources.
    ///
    /// Example: lightplanner mcp --robot ur3-tabletop
    Mcp(Box<mcp::McpArgs>),
    /// The packs of a running `serve`: list (versions kept, reload log), use NAME@VERSION,
    /// rollback NAME. A changed pack on disk is reloaded by the server between steps.
    ///
    /// Example: lightplanner packs rollback push
    Packs(pack::PacksArgs),
    /// Build skill packs written in C, Python or JavaScript (or Rust outside this workspace)
    /// into the component their pack.toml names, from the `[build]` section. Needs each
    /// language's pinned toolchain (`bash sdk/toolchains.sh`); the built-in Rust packs build
    /// with cargo and need nothing here.
    ///
    /// Example: lightplanner build plugins/push
    Build(pack::BuildArgs),
    /// Run the conformance suite on skill packs, whatever their language: consistency (the
    /// rules of `check`), the behaviour cases of each pack's conformance.json in the
    /// simulator, schema-breaking calls refused before entering the component, and a fuel
    /// fault contained. Exit 1 when a check fails.
    ///
    /// Example: lightplanner conformance plugins/push
    Conformance(pack::ConformanceArgs),
    /// Pin a pack: write the sha256 of its component and schema files into its pack.toml
    /// `[pins]`; from then on a changed component or tool description refuses the load until
    /// it is reviewed and re-pinned. `check --bless` re-pins the packs it rewrites.
    ///
    /// Example: lightplanner pin plugins/push --no-component
    Pin(pack::PinArgs),
    /// Scaffold something new: `new skill --lang rust|c|python|js NAME` writes a pack
    /// (manifest, schema, code, build line) that builds and passes `check` unchanged.
    #[command(subcommand)]
    New(pack::NewCommand),
    /// Draw the camera image of a scene: the objects, and the box and label of every
    /// detection of every object at that seed (noisy for seeds other than 0).
    ///
    /// Example: lightplanner render --scene kitchen-drawer -o kitchen.png
    Render(inspect::RenderArgs),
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
        Command::Check(args) => inspect::check(args),
        Command::Skills(args) => inspect::skills(args),
        Command::Call(args) => inspect::call(args),
        Command::Tasks(args) => inspect::tasks(args),
        Command::Oracle(args) => inspect::oracle(args),
        Command::Render(args) => inspect::render(args),
        Command::Run(args) => run::run(*args),
        Command::Replay(args) => run::replay(args),
        Command::Model(command) => model::run(command),
        Command::GenerateTasks(args) => generate::generate(args),
        Command::Bank(command) => generate::bank(command),
        Command::Dataset(args) => generate::dataset(args),
        Command::Finetune(args) => finetune::run(*args),
        Command::Bench(command) => bench::run(command),
        Command::Eval(args) => eval::run(*args),
        Command::Build(args) => pack::build(args),
        Command::Serve(args) => serve::run(*args),
        Command::ServeLlm(args) => serve_llm::run(*args),
        Command::Mcp(args) => mcp::run(*args),
        Command::New(command) => pack::new(command),
        Command::Conformance(args) => pack::conformance(args),
        Command::Pin(args) => pack::pin(args),
        Command::Packs(args) => pack::packs(args),
    }
}
