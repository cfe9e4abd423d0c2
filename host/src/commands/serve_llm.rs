//! `lightplanner serve-llm`: parse the arguments, load the model, bind and serve.

use super::model::Toggle;
use anyhow::{Result, bail};
use clap::Args;
use lightplanner::llm::weights::WeightLayout;
use lightplanner::model::{LocalOptions, ModelSpec};
use lightplanner::serve::listen::{self, ConnectionLimits};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `lightplanner serve-llm`.
#[derive(Debug, Args)]
pub struct ServeLlmArgs {
    /// The model: a registry name (pulled on first use) or gguf:PATH.
    #[arg(long, default_value = "qwen2.5-coder-1.5b-instruct")]
    model: String,
    /// Address to listen on. Anything but loopback needs --token.
    #[arg(long, default_value = "127.0.0.1:8081")]
    addr: SocketAddr,
    /// Bearer token every request must carry (`Authorization: Bearer TOKEN`; the OpenAI
    /// clients send their api_key so).
    #[arg(long, env = "LIGHTPLANNER_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Requests waiting for the model at most (one is decoded at a time); past it a request
    /// gets 429.
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..=1024))]
    queue: u32,
    /// Threads for inference (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Context-size limit in tokens (prompt and reply).
    #[arg(long, default_value_t = lightplanner::llm::DEFAULT_CONTEXT)]
    context: usize,
    /// How the weights are held (`mapped` or `repacked`, as for `run`).
    #[arg(long, default_value = "mapped")]
    weights: WeightLayout,
    /// Keep the KV cache of long prompt prefixes on disk across processes (as for `run`).
    #[arg(long, value_enum, default_value_t = Toggle::On)]
    prefix_cache: Toggle,
    /// A chat template overriding the model's own: a tokenizer_config.json or a Jinja file.
    #[arg(long)]
    chat_template: Option<PathBuf>,
    /// Connections open at once (streams included); one past it is closed at once.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..=4096))]
    max_connections: u32,
    /// Seconds a client has to send a request's headers before its connection is closed.
    #[arg(long, default_value_t = 10.0)]
    header_timeout: f64,
}

/// Serve until killed.
pub fn run(args: ServeLlmArgs) -> Result<ExitCode> {
    if args.token.as_deref().is_some_and(|t| t.len() < 8) {
        bail!("--token: use at least 8 characters");
    }
    if !args.addr.ip().is_loopback() && args.token.is_none() {
        bail!("--addr {} is not loopback: give --token (or LIGHTPLANNER_TOKEN)", args.addr);
    }
    if !(args.header_timeout.is_finite() && (0.05..=600.0).contains(&args.header_timeout)) {
        bail!("--header-timeout {}: give seconds between 0.05 and 600", args.header_timeout);
    }
    let spec: ModelSpec = args.model.parse()?;
    if !matches!(spec, ModelSpec::Gguf(_) | ModelSpec::Registry(_)) {
        bail!("--model {}: serve-llm serves a local model (a registry name or gguf:PATH)", args.model);
    }
    let local = LocalOptions {
        threads: args.threads,
        context: args.context,
        weights: args.weights,
        prefix_cache: (args.prefix_cache == Toggle::On).then(lightplanner::llm::prefix_store::PrefixStore::default_dir),
        ..LocalOptions::default()
    };
    let server = lightplanner::serve_llm::start(
        &spec,
        local,
        args.chat_template.clone(),
        args.queue as usize,
        Box::new(super::model::Bar::default()),
    )?;
    let model = server.model.clone();
    let app = lightplanner::serve_llm::http::router(server, args.token);
    let limits = ConnectionLimits {
        max_connections: args.max_connections as usize,
        header_timeout: std::time::Duration::from_secs_f64(args.header_timeout),
    };
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(args.addr).await?;
        eprintln!(
            "lightplanner serve-llm: {model} on http://{}/v1 (POST /v1/chat/completions, GET /v1/models)",
            listener.local_addr()?
        );
        listen::serve(listener, app, limits).await?;
        Ok::<_, anyhow::Error>(())
    })?;
    Ok(ExitCode::SUCCESS)
}
