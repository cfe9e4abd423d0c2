//! Skill annotations: what a skill declares about itself beyond its parameters, once, in its
//! pack's `pack.toml` (never inside `parameters`, so the schema a component derives from its
//! code, and every pin on it, stay as they are). The host reads these instead of guessing from
//! skill names.
//!
//! The vocabulary starts with the skill's [`Role`]; it is meant to grow the same way (the object
//! kinds an argument accepts, preconditions and effects over the state the host tracks), each
//! entry validated by `lightplanner check`.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// What part a skill plays in a plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Perception that returns detections (labels and boxes) the planner may act on next.
    Detection,
    /// Reads the world without moving anything and returns something other than boxes
    /// (a measurement, the faces in view).
    Sense,
    /// Moves something (the arm, the gripper, the base): asked about under `--approve`, counted
    /// in the action chain. The default, so an unannotated skill is treated as the riskiest kind.
    #[default]
    Motion,
    /// Ends the task (`taskFinish`): the planner stops when it succeeds.
    Finish,
}

impl Role {
    /// Every role, for messages.
    pub const ALL: [Role; 4] = [Role::Detection, Role::Sense, Role::Motion, Role::Finish];

    /// The role's name as `pack.toml` spells it.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Detection => "detection",
            Role::Sense => "sense",
            Role::Motion => "motion",
            Role::Finish => "finish",
        }
    }

    /// Whether a call of this skill moves something.
    pub fn moves(self) -> bool {
        self == Role::Motion
    }

    /// Whether a call counts toward the task's action chain (the paper's count: the finishing
    /// call does not).
    pub fn counts(self) -> bool {
        self != Role::Finish
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Everything a skill declares in `pack.toml` beside its schema file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Annotations {
    /// Its role.
    pub role: Role,
}

/// The annotations of a robot's skills by name: what the planner, the oracle, the judge and
/// task validation ask instead of testing names.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Annotated(pub BTreeMap<String, Annotations>);

impl Annotated {
    /// The role of `skill` ([`Role::Motion`] for a skill not listed).
    pub fn role(&self, skill: &str) -> Role {
        self.0.get(skill).map_or(Role::default(), |a| a.role)
    }

    /// The skills with `role`, by name.
    pub fn with_role(&self, role: Role) -> impl Iterator<Item = &str> {
        self.0.iter().filter(move |(_, a)| a.role == role).map(|(name, _)| name.as_str())
    }

    /// Whether `skill` is listed.
    pub fn contains(&self, skill: &str) -> bool {
        self.0.contains_key(skill)
    }
}
