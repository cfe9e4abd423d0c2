//! `lightplanner serve`: parse the arguments, build the model factory, bind and serve.

use anyhow::{Result, bail};
use clap::Args;
use lightplanner::model::{ModelSpec, OpenOptions};
use lightplanner::serve::{self, ServeModel};
use std::net::SocketAddr;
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
    /// openai:URL[#model] (an OpenAI-compatible endpoint).
    #[arg(long, default_value = "qwen2.5-coder-1.5b-instruct")]
    model: String,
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
    let spec: ModelSpec = args.model.parse()?;
    if matches!(spec, ModelSpec::Replay(_)) {
        bail!(
            "--model {spec:?}: a replay: trace holds one run; serve plans with `scripted`, a local model or openai:URL"
        );
    }
    let (options, constrain) =
        (OpenOptions { local: args.local.options(), ..OpenOptions::default() }, args.local.constrain);
    let examples = super::run::examples_for(&args.model, None);
    let factory: serve::ModelFactory = Box::new(move || {
        let source = lightplanner::model::open(&spec, &options, &mut super::model::Bar::default())?;
        Ok(ServeModel { source, constrain, examples })
    });
    let shared = serve::start(&args.robot, factory)?;
    let app = serve::api::router(shared, args.token);
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(args.addr).await?;
        eprintln!(
            "lightplanner serve: robot {} on http://{} (GET /skills, POST /tasks, GET /tasks/ID/events)",
            args.robot,
            listener.local_addr()?
        );
        axum::serve(listener, app).await?;
        Ok::<_, anyhow::Error>(())
    })?;
    Ok(ExitCode::SUCCESS)
}
