//! The simulator-backed task layer: task files and their schema, the goal checker on hand-made
//! states, the scripted oracle on every shipped task (seed 0 and perturbed seeds), determinism,
//! and the `tasks` / `oracle` / `render` commands as a user runs them.

mod cli;
mod goals;
mod oracle;
mod sizes;
mod stacked;
mod tasks;
mod world;

use lightplanner::task::{self, Task};

/// Every shipped task, loaded by name.
pub fn shipped() -> Vec<Task> {
    let tasks = task::builtin().unwrap_or_else(|e| panic!("a shipped task does not load: {e}"));
    assert!(!tasks.is_empty(), "no tasks are shipped");
    tasks
}
