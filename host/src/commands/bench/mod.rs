//! `lightplanner bench`: benchmarks that print figures, one file per subcommand, with the one
//! percentile rule they share in [`stats`].

mod constrain;
mod llm;
mod packs;
mod reload;
mod speculative;
pub mod stats;
mod task;
mod tool_calls;

use anyhow::Result;
use clap::Subcommand;
use std::process::ExitCode;

/// `bench` subcommands.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Local model speed: prefill/decode tokens/s, peak RSS, per-step latency with and without
    /// the prefix cache.
    Llm(llm::LlmArgs),
    /// Constrained decoding on real planning steps: invalid actions per `--constrain` mode,
    /// mask time per token (p50/p99) and its share of decode, forced vs sampled tokens.
    Constrain(constrain::ConstrainArgs),
    /// Speculative decoding on real planning steps: plain and drafted decode speed, the
    /// acceptance rate, and whether every reply is token for token the same.
    Speculative(speculative::SpeculativeArgs),
    /// Skill packs per language: component size, cold load (compile), cached load, and a warm
    /// call (fresh instance + invoke) of each pack's first conformance case.
    Packs(packs::PacksArgs),
    /// Live pack reload: swap latency with a warm compile cache, and N swaps during a running
    /// task loop with no failed or lost step.
    Reload(reload::ReloadArgs),
    /// One task end to end, a fresh `run` process per run: start to exit, loading, the wait for
    /// the first token, and per step prefill, forced and sampled tokens, decode and skill time;
    /// medians over `--runs`. Example: lightplanner bench task --runs 3 -- --prefix-cache off
    Task(task::TaskArgs),
    /// An OpenAI-compatible endpoint's tool calls (ours or a peer's): valid calls of the right
    /// function, right arguments, text answers where no tool fits, first-piece and total
    /// latency. Example: lightplanner bench tool-calls --url http://127.0.0.1:8081/v1
    ToolCalls(tool_calls::ToolCallsArgs),
}

/// Run a `bench` subcommand.
pub fn run(command: BenchCommand) -> Result<ExitCode> {
    match command {
        BenchCommand::Llm(args) => llm::run(args),
        BenchCommand::Constrain(args) => constrain::run(args),
        BenchCommand::Speculative(args) => speculative::run(args),
        BenchCommand::Packs(args) => packs::run(args),
        BenchCommand::Reload(args) => reload::run(args),
        BenchCommand::Task(args) => task::run(args),
        BenchCommand::ToolCalls(args) => tool_calls::run(args),
    }
}
