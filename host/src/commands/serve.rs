//! `lightplanner serve`: parse the arguments, build the model factory, bind and serve.

use anyhow::{Result, bail};
use clap::Args;
use lightplanner::model::{ModelSpec, OpenOptions};
use lightplanner::serve::{self, ServeModel};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `lightplanner serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Robot profile: a built-in name or a path.
    #[arg(long, default_value = "ur3-tabletop")]
    robot: String,
    /// Address to listen on. Anything but loopback needs --token.
    #[arg(long, default_value = "127.0.0.1:8080")]
    addr: SocketAddr,
    /// Bearer token every request must carry (`Authorization: Bearer TOKEN`).
    #[arg(long, env = "LIGHTPLANNER_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// The planner model: `scripted` (the reference plans), a registry name, gguf:PATH, or
    /// openai:URL[#model] (an OpenAI-compatible endpoint). Give it several times to let each
    /// task choose (`"model": SPEC`); the first is the default. A model loads on its first task.
    #[arg(long, default_value = "qwen2.5-coder-1.5b-instruct")]
    model: Vec<String>,
    /// A folder clients may name tasks in (`{"task": "mine/sort.json"}`): read inside it only,
    /// regular files only, symlinks resolved. Without it a client sends a shipped task's name or
    /// the task itself as JSON, never a path on this machine.
    #[arg(long, value_name = "DIR")]
    task_dir: Option<PathBuf>,
    /// Finished tasks kept in memory (status, events, trace); the oldest is dropped past it.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..))]
    history: u32,
    /// Write each task's trace to DIR/serve-START-task-ID.jsonl as it runs, so nothing is lost
    /// when its record is dropped from memory.
    #[arg(long, value_name = "DIR")]
    trace_dir: Option<PathBuf>,
    /// Connections open at once (event streams included); one past it is closed at once.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..=4096))]
    max_connections: u32,
    /// Seconds a client has to send a request's headers before its connection is closed.
    #[arg(long, default_value_t = 10.0)]
    header_timeout: f64,
    /// Also serve the robot's skills as MCP tools at /mcp (streamable HTTP, the same token and
    /// Origin rules), on a world of their own; a motion call is refused while a task runs.
    #[arg(long)]
    mcp: bool,
    #[command(flatten)]
    local: super::model::LocalArgs,
}

/// Serve until killed.
pub fn run(args: ServeArgs) -> Result<ExitCode> {
    if args.token.as_deref().is_some_and(|t| t.len() < 8) {
        bail!("--token: use at least 8 characters");
    }
    if !args.addr.ip().is_loopback() && args.token.is_none() {
        bail!(
            "--addr {} is not loopback: give --token (or LIGHTPLANNER_TOKEN) so that not anyone can drive the robot",
            args.addr
        );
    }
    let mut models: serve::Models = Vec::new();
    for name in &args.model {
        let spec: ModelSpec = name.parse()?;
        if matches!(spec, ModelSpec::Replay(_)) {
            bail!(
                "--model {spec:?}: a replay: trace holds one run; serve plans with `scripted`, a local model or openai:URL"
            );
        }
        if models.iter().any(|(n, _)| n == name) {
            bail!("--model {name} is given twice");
        }
        let (options, constrain) =
            (OpenOptions { local: args.local.options(), ..OpenOptions::default() }, args.local.constrain);
        let examples = super::run::examples_for(name, None);
        let factory: serve::ModelFactory = Box::new(move || {
            let source = lightplanner::model::open(&spec, &options, &mut super::model::Bar::default())?;
            Ok(ServeModel { source, constrain, examples })
        });
        models.push((name.clone(), factory));
    }
    if !(args.header_timeout.is_finite() && (0.05..=600.0).contains(&args.header_timeout)) {
        bail!("--header-timeout {}: give seconds between 0.05 and 600", args.header_timeout);
    }
    let rules = serve::submit::SubmitRules::new(args.task_dir.as_deref())
        .map_err(|e| anyhow::anyhow!("--task-dir {}: {e}", args.task_dir.clone().unwrap_or_default().display()))?;
    let options = serve::ServeOptions { rules, history: args.history as usize, trace_dir: args.trace_dir };
    let limits = serve::listen::ConnectionLimits {
        max_connections: args.max_connections as usize,
        header_timeout: std::time::Duration::from_secs_f64(args.header_timeout),
    };
    let shared = serve::start(&args.robot, models, options)?;
    let mut app = serve::api::router(shared, args.token.clone());
    if args.mcp {
        let controller = lightplanner::mcp::open(&args.robot, None, 0, None)?;
        app = app.merge(lightplanner::mcp::http_router(controller, args.token));
    }
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(args.addr).await?;
        eprintln!(
            "lightplanner serve: robot {} on http://{} (the console at /; GET /skills, POST /tasks, GET /tasks/ID/events{})",
            args.robot,
            listener.local_addr()?,
            if args.mcp { ", MCP at /mcp" } else { "" }
        );
        serve::listen::serve(listener, app, limits).await?;
        Ok::<_, anyhow::Error>(())
    })?;
    Ok(ExitCode::SUCCESS)
}
