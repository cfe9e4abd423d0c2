//! The backend a robot's capabilities are served by, made from its parsed profile: the
//! simulator on a scene (the product's default world) or the mock that refuses nothing and
//! moves nothing. A real robot bridge would be one more arm of [`Backing`].

use super::profile::RobotProfile;
use crate::capability::backend::Backend;
use crate::capability::mock::MockBackend;
use crate::capability::sim::SimBackend;
use crate::catalog::{self, Location};
use crate::diagnostic::Diagnostic;
use lightplanner_sim::Scene;

/// Where a robot's backend gets its world.
pub enum Backing<'a> {
    /// What the profile asks for: the simulator on `scene` (a built-in name or a path; default:
    /// the profile's own scene) at trial seed `seed`, or the mock.
    Profile {
        /// A scene overriding the profile's.
        scene: Option<&'a str>,
        /// Trial seed: placement jitter and perception noise (0: none).
        seed: u64,
    },
    /// The simulator on an already loaded scene (a task's); the profile must use the simulator.
    Scene {
        /// The scene.
        scene: &'a Scene,
        /// Where it came from, for messages.
        origin: &'a Location,
        /// Trial seed.
        seed: u64,
    },
    /// This backend, whatever the profile says (tests; a bridge the caller made).
    Given(Box<dyn Backend>),
}

impl Default for Backing<'_> {
    fn default() -> Self {
        Backing::Profile { scene: None, seed: 0 }
    }
}

impl Backing<'_> {
    /// The backend for `profile` (read from `location`). `Err` names what is missing.
    pub fn backend(self, profile: &RobotProfile, location: &Location) -> Result<Box<dyn Backend>, Diagnostic> {
        let simulated = |scene: &Scene, origin: &Location, seed: u64| -> Result<Box<dyn Backend>, Diagnostic> {
            let backend = SimBackend::new(scene, seed).map_err(|e| Diagnostic::file(origin, e.to_string()))?;
            Ok(Box::new(backend))
        };
        match (self, profile.backend.as_str()) {
            (Backing::Given(backend), _) => Ok(backend),
            (Backing::Profile { .. }, "mock") => Ok(Box::new(MockBackend::new())),
            (Backing::Profile { scene, seed }, "sim") => {
                let reference = scene.or(profile.scene.as_deref()).ok_or_else(|| {
                    Diagnostic::new(
                        location,
                        "scene",
                        format!("robot '{}' runs in the simulator and needs a scene (--scene NAME|PATH)", profile.name),
                    )
                })?;
                let origin = catalog::scene(reference).ok_or_else(|| {
                    Diagnostic::file(
                        reference,
                        format!(
                            "unknown scene: not built in ({}) and not a file",
                            catalog::builtin_scenes().join(", ")
                        ),
                    )
                })?;
                simulated(&crate::capability::sim::load_scene(&origin)?, &origin, seed)
            }
            (Backing::Scene { scene, origin, seed }, "sim") => simulated(scene, origin, seed),
            (Backing::Scene { .. }, other) => Err(Diagnostic::new(
                location,
                "backend",
                format!(
                    "robot '{}' uses backend '{other}'; tasks run in the simulator (backend \"sim\")",
                    profile.name
                ),
            )),
            (_, other) => Err(Diagnostic::new(
                location,
                "backend",
                format!("robot '{}': unknown backend '{other}'", profile.name),
            )),
        }
    }
}
