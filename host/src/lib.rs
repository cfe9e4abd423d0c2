//! lightplanner: a lightweight LLM plans robot tasks by calling sandboxed WASM skills.
//!
//! The data flows one way: task ([`task`]) -> planner ([`planner`]: prompt, grammar, loop) ->
//! model ([`model`], local inference in [`llm`]) -> action parser ([`action`]) -> validator
//! ([`schema`]) -> dispatcher ([`robot`]) -> skill component ([`runtime`], packs in [`pack`]) ->
//! capability ([`capability`]) -> backend -> [`outcome`] -> [`memory`] -> next step, recorded
//! in a [`trace`]. `docs/architecture.md` maps each arrow to its folder; a test keeps the
//! modules in layers (a module uses only the layers below it).
//!
//! This crate is the host runtime and the CLI's library; the commands live in the binary.

pub mod action;
pub mod annotation;
pub mod capability;
pub mod catalog;
pub mod check;
pub mod conformance;
pub mod diagnostic;
pub mod eval;
pub mod examples;
pub mod finetune;
pub mod generate;
pub mod goal;
pub mod llm;
pub mod mcp;
pub mod memory;
pub mod model;
pub mod oracle;
pub mod outcome;
pub mod pack;
pub mod plan;
pub mod planner;
pub mod progress;
pub mod queries;
pub mod reasoning;
pub mod robot;
pub mod runtime;
pub mod schema;
pub mod serve;
pub mod serve_llm;
pub mod shared;
pub mod stacked;
pub mod targets;
pub mod task;
pub mod trace;

pub use outcome::{Cause, Outcome, Status};
pub use robot::Robot;
