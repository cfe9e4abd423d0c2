//! Every integration test in one binary (wasmtime's layout): one link of wasmtime, candle and
//! axum instead of one per area, a module per area, and the helpers they share in [`support`].
//!
//! - `runtime`: the skill runtime's fault classes (traps, loops, limits, grants, loading);
//!   `.ci/run` runs it a second time with `LIGHTPLANNER_POOLING=0` (filter `runtime::`).
//! - `sim`: tasks, goals, the oracle, and the task commands.
//! - `planner`: the loop, memory, the step grammar, the OpenAI-compatible backend.
//! - `eval`: the judge and the benchmark command.
//! - `llm`: the real-model tests on SmolLM2-135M (they fail, not skip, without the model).
//! - `conformance`: the conformance suite over every pack.
//! - `cli`: the binary as a user runs it (the journal, resume and the emergency stop too).
//! - `fuzz`: proptest over the parser, the step grammar, the loaders and the trace readers.
//! - `layers`: the library's modules stay in their layers.

mod cli;
mod conformance;
mod dataset;
mod eval;
mod fuzz;
mod generate;
mod layers;
mod llm;
mod planner;
mod runtime;
mod sim;
mod support;
