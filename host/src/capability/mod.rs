//! Capabilities: the host interfaces a pack may import, what serves them (a backend), and the
//! checks the host applies to every command before a backend sees it.
//!
//! Data flows skill -> capability (host impl, safety envelope) -> backend worker -> backend.

pub mod backend;
pub mod estop;
pub mod faults;
pub mod mock;
pub mod safety;
pub mod sim;

use serde::{Deserialize, Serialize};

/// One host interface of the WIT package, granted per robot profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Capability {
    /// Camera and open-vocabulary detection.
    Perception,
    /// Arm motion and gripper.
    Arm,
    /// Fine-grained feedback on a failure.
    Evaluator,
    /// Diagnostics into the trace.
    Log,
    /// The mobile base: sites, navigation, following (WIT 0.2.0 on).
    Base,
    /// Face identification (WIT 0.2.0 on).
    Faces,
}

impl Capability {
    /// Every capability, in WIT order.
    pub const ALL: [Capability; 6] = [
        Capability::Perception,
        Capability::Arm,
        Capability::Evaluator,
        Capability::Log,
        Capability::Base,
        Capability::Faces,
    ];

    /// The WIT interface name (`perception`, ...).
    pub fn interface(self) -> &'static str {
        match self {
            Capability::Perception => "perception",
            Capability::Arm => "arm",
            Capability::Evaluator => "evaluator",
            Capability::Log => "log",
            Capability::Base => "base",
            Capability::Faces => "faces",
        }
    }

    /// The capability a WIT interface name stands for.
    pub fn from_interface(name: &str) -> Option<Capability> {
        Capability::ALL.into_iter().find(|c| c.interface() == name)
    }
}

impl std::fmt::Display for Capability {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.interface())
    }
}
