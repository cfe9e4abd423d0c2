//! The simulator-backed task layer: task files and their schema, the goal checker on hand-made
//! states, the scripted oracle on every shipped task (seed 0 and perturbed seeds), determinism,
//! and the `tasks` / `oracle` / `render` commands as a user runs them.

mod cli;
mod goals;
mod oracle;
mod tasks;

use lightplanner::task::{self, Task};
use std::path::PathBuf;

/// The repository root (tests run from `host/`).
pub fn repo_root() -> PathBuf {
    // At run time (cargo sets it for the test process): a binary reused from a checkout elsewhere
    // sharing the target directory must still read this checkout.
    let manifest =
        std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from);
    manifest.parent().unwrap().to_path_buf()
}

/// Every shipped task, loaded by name.
pub fn shipped() -> Vec<Task> {
    let tasks = task::builtin().unwrap_or_else(|e| panic!("a shipped task does not load: {e}"));
    assert!(!tasks.is_empty(), "no tasks are shipped");
    tasks
}
