//! lightplanner: a lightweight LLM plans robot tasks by calling sandboxed WASM skills.
//!
//! The data flows one way: task -> planner -> model -> parser -> validator ([`schema`]) ->
//! dispatcher ([`dispatch`]) -> skill component ([`runtime`]) -> capability ([`capability`])
//! -> backend -> [`outcome`] -> memory. This crate is the host runtime and the CLI's library.

pub mod capability;
pub mod catalog;
pub mod check;
pub mod conformance;
pub mod dispatch;
pub mod eval;
pub mod goal;
pub mod llm;
pub mod manifest;
pub mod model;
pub mod oracle;
pub mod outcome;
pub mod pack_build;
pub mod pin;
pub mod planner;
pub mod runtime;
pub mod scaffold;
pub mod schema;
pub mod serve;
pub mod task;

pub use dispatch::Robot;
pub use outcome::{Cause, Outcome, Status};
