//! Capabilities: the host interfaces a pack may import, what serves them (a backend), and the
//! checks the host applies to every command before a backend sees it.
//!
//! Data flows skill -> capability (host impl, safety envelope) -> backend worker -> backend.

pub mod backend;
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

/// The backend a robot profile asks for: the simulator on `scene` (or the profile's default
/// scene) at trial seed `seed`, or the mock. `Err` explains what is missing.
pub fn create_backend(
    profile: &crate::manifest::RobotProfile,
    scene: Option<&str>,
    seed: u64,
) -> Result<Box<dyn backend::Backend>, String> {
    match profile.backend.as_str() {
        "mock" => Ok(Box::new(mock::MockBackend::new())),
        "sim" => {
            let reference = scene.or(profile.scene.as_deref()).ok_or_else(|| {
                format!("robot '{}' runs in the simulator and needs a scene (--scene NAME|PATH)", profile.name)
            })?;
            let location = sim::scene_location(reference).ok_or_else(|| {
                format!(
                    "unknown scene '{reference}': not built in ({}) and not a file",
                    sim::builtin_scenes().join(", ")
                )
            })?;
            let scene = sim::load_scene(&location)?;
            let backend = sim::SimBackend::new(&scene, seed).map_err(|e| format!("{location}: {e}"))?;
            Ok(Box::new(backend))
        }
        other => Err(format!("robot '{}': unknown backend '{other}'", profile.name)),
    }
}
