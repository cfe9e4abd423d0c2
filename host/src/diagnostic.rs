//! One diagnostic type for every file the host reads: which file, which field, and why. Pack
//! manifests, robot profiles, skill schemas, tasks and scenes all report their faults this way,
//! so `check` can list them and every command can print them the same way.

use serde::{Deserialize, Serialize};
use std::fmt;

/// The field of a diagnostic about a whole file (it cannot be read, it is not JSON).
pub const WHOLE_FILE: &str = "-";

/// One thing wrong with an input: `file: field: reason`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[error("{file}: {field}: {reason}")]
pub struct Diagnostic {
    /// The file (a path, or a built-in file's name).
    pub file: String,
    /// Where in it: a TOML key (`safety.max_speed`), a JSON pointer (`/parameters`), a task
    /// path (`plan[2].target`), or [`WHOLE_FILE`].
    pub field: String,
    /// What is wrong, in words a user can act on.
    pub reason: String,
}

impl Diagnostic {
    /// A diagnostic about `field` of `file`.
    pub fn new(file: impl fmt::Display, field: impl Into<String>, reason: impl Into<String>) -> Self {
        let field = field.into();
        Self {
            file: file.to_string(),
            field: if field.is_empty() { WHOLE_FILE.into() } else { field },
            reason: reason.into(),
        }
    }

    /// A diagnostic about the whole of `file`.
    pub fn file(file: impl fmt::Display, reason: impl Into<String>) -> Self {
        Self::new(file, WHOLE_FILE, reason)
    }
}

/// Everything wrong with an input that was inspected whole (a robot and its packs): a load
/// refuses with all of them, so one run shows every fault.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub struct Diagnostics(pub Vec<Diagnostic>);

impl fmt::Display for Diagnostics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, d) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{d}")?;
        }
        Ok(())
    }
}

impl From<Diagnostic> for Diagnostics {
    fn from(d: Diagnostic) -> Self {
        Self(vec![d])
    }
}
