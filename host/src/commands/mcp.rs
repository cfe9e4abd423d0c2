//! `lightplanner mcp`: open the robot, then serve its skills over stdio or streamable HTTP.

use anyhow::{Context, Result, bail};
use clap::Args;
use lightplanner::mcp::{self, controller::Operator};
use lightplanner::serve::listen::ConnectionLimits;
use std::io::BufReader;
use std::net::SocketAddr;
use std::process::ExitCode;

/// Arguments of `lightplanner mcp`.
#[derive(Debug, Args)]
pub struct McpArgs {
    #[command(flatten)]
    world: super::WorldArgs,
    /// Serve streamable HTTP at http://ADDR/mcp instead of stdio. Anything but loopback needs
    /// --token.
    #[arg(long, value_name = "ADDR")]
    http: Option<SocketAddr>,
    /// Bearer token every HTTP request must carry (`Authorization: Bearer TOKEN`).
    #[arg(long, env = "LIGHTPLANNER_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Ask the operator before each motion call (y / n / s): on this terminal (/dev/tty) with
    /// stdio, whose stdin and stdout are the protocol's; on stdin with --http.
    #[arg(long)]
    approve: bool,
    /// HTTP connections open at once; one past it is closed at once.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..=4096))]
    max_connections: u32,
}

/// Serve until the client (stdio) or the process (HTTP) ends.
pub fn run(args: McpArgs) -> Result<ExitCode> {
    if args.token.as_deref().is_some_and(|t| t.len() < 8) {
        bail!("--token: use at least 8 characters");
    }
    if let Some(addr) = args.http
        && !addr.ip().is_loopback()
        && args.token.is_none()
    {
        bail!(
            "--http {addr} is not loopback: give --token (or LIGHTPLANNER_TOKEN) so that not anyone can drive the robot"
        );
    }
    let operator = if args.approve { Some(operator(args.http.is_none())?) } else { None };
    let controller = mcp::open(&args.world.robot, args.world.scene.as_deref(), args.world.seed, operator)?;
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(async move {
        match args.http {
            None => {
                eprintln!("lightplanner mcp: robot {} on stdio", args.world.robot);
                mcp::serve_stdio(controller).await?;
                Ok::<_, anyhow::Error>(())
            }
            Some(addr) => {
                let app = mcp::http_router(controller, args.token);
                let listener = tokio::net::TcpListener::bind(addr).await.with_context(|| format!("--http {addr}"))?;
                eprintln!("lightplanner mcp: robot {} on http://{}/mcp", args.world.robot, listener.local_addr()?);
                let limits = ConnectionLimits {
                    max_connections: args.max_connections as usize,
                    header_timeout: std::time::Duration::from_secs(10),
                };
                lightplanner::serve::listen::serve(listener, app, limits).await?;
                Ok(())
            }
        }
    })?;
    Ok(ExitCode::SUCCESS)
}

/// The operator's prompt: the controlling terminal when stdin/stdout carry the protocol.
fn operator(stdio: bool) -> Result<Operator> {
    if stdio {
        let tty = std::fs::OpenOptions::new().read(true).write(true).open("/dev/tty").context(
            "--approve over stdio asks on the terminal (/dev/tty), and there is none; serve with --http to be asked on stdin",
        )?;
        let mut input = BufReader::new(tty.try_clone()?);
        let mut output = tty;
        Ok(Box::new(move |action| super::terminal::ask_operator(action, &mut input, &mut output)))
    } else {
        Ok(Box::new(move |action| {
            super::terminal::ask_operator(action, &mut std::io::stdin().lock(), &mut std::io::stderr())
        }))
    }
}
