//! Skill annotations: what a skill declares about itself beyond its parameters, once, in its
//! pack's `pack.toml` (never inside `parameters`, so the schema a component derives from its
//! code, and every pin on it, stay as they are). The host reads these instead of guessing from
//! skill names.
//!
//! The vocabulary: the skill's [`Role`]; the [`Kind`]s of object whose detected box it may act
//! on (`acts_on`: `pick` graspable things, `pushButton` buttons, `put` surfaces and
//! containers); its preconditions ([`Condition`], `requires`) and effects ([`Effect`],
//! `effects`) over the state the host tracks (the gripper, the drawers, the buttons). Every
//! entry is validated by `lightplanner check`; the step grammar offers, and the dispatcher
//! runs, only calls whose annotations hold ([`crate::robot`]'s feasibility check).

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

/// What kind of thing a detected object is, as far as a skill is concerned. A robot profile
/// maps its detector's label words to kinds (`[kinds]`: `block = ["graspable", "surface"]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// Can be picked up (a block).
    Graspable,
    /// Something can be put on it (a plate, a block to stack on, the table).
    Surface,
    /// Something can be put into it (a bowl, a box, an open drawer).
    Container,
    /// A drawer's handle (what `open` and `close` pull and push).
    Handle,
    /// A push button.
    Button,
    /// A dirty area to wipe.
    Stain,
    /// A person.
    Person,
}

impl Kind {
    /// Every kind, for messages.
    pub const ALL: [Kind; 7] =
        [Kind::Graspable, Kind::Surface, Kind::Container, Kind::Handle, Kind::Button, Kind::Stain, Kind::Person];

    /// The kind's name as files spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Graspable => "graspable",
            Kind::Surface => "surface",
            Kind::Container => "container",
            Kind::Handle => "handle",
            Kind::Button => "button",
            Kind::Stain => "stain",
            Kind::Person => "person",
        }
    }
}

impl std::fmt::Display for Kind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A state a skill needs before it can run, over what the host tracks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Condition {
    /// The gripper holds nothing (read from the arm).
    HandEmpty,
    /// The gripper holds something (read from the arm).
    Holding,
    /// The drawer whose handle the call acts on is not known to be open.
    DrawerClosed,
    /// The drawer whose handle the call acts on is not known to be closed.
    DrawerOpen,
}

impl Condition {
    /// The condition as files spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Condition::HandEmpty => "hand-empty",
            Condition::Holding => "holding",
            Condition::DrawerClosed => "drawer-closed",
            Condition::DrawerOpen => "drawer-open",
        }
    }
}

/// What a successful call changes in the state the host tracks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Effect {
    /// The drawer acted on is now open.
    DrawerOpen,
    /// The drawer acted on is now closed.
    DrawerClosed,
}

impl Effect {
    /// The effect as files spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Effect::DrawerOpen => "drawer-open",
            Effect::DrawerClosed => "drawer-closed",
        }
    }
}

/// Everything a skill declares in `pack.toml` beside its schema file.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Annotations {
    /// Its role.
    pub role: Role,
    /// The kinds of object its detection-sourced box may belong to (empty: any).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub acts_on: Vec<Kind>,
    /// What must hold before it runs.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub requires: Vec<Condition>,
    /// What it changes when it succeeds (beyond the gripper, which the host reads).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub effects: Vec<Effect>,
}

impl Annotations {
    /// Whether a successful call leaves every object where it was: a motion that acts only on
    /// buttons and stains (a press, a wipe), which stay put, and changes no drawer. The boxes
    /// seen before it still hold, so the planner does not offer the same looks again.
    pub fn leaves_boxes(&self) -> bool {
        self.role == Role::Motion
            && self.effects.is_empty()
            && !self.acts_on.is_empty()
            && self.acts_on.iter().all(|kind| matches!(kind, Kind::Button | Kind::Stain))
    }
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

    /// The annotations of `skill`, if it is listed.
    pub fn of(&self, skill: &str) -> Option<&Annotations> {
        self.0.get(skill)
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

/// A robot profile's map from its detector's label words to kinds (`[kinds]` of the profile):
/// a label's kinds are those of its last listed word, the head noun ("red drawer handle" ->
/// handle, "blue block" -> graspable and surface). A label no word of which is listed has no
/// known kind, and the kind checks let it pass.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct KindMap(pub BTreeMap<String, Vec<Kind>>);

impl KindMap {
    /// The kinds of the object a detection labelled `label` shows, if any word is listed.
    pub fn kinds_of(&self, label: &str) -> Option<&[Kind]> {
        lightplanner_sim::perception::query_words(label)
            .iter()
            .rev()
            .find_map(|word| self.0.get(word.as_str()))
            .map(Vec::as_slice)
    }

    /// Whether an object labelled `label` may be acted on by a skill that `acts_on` these kinds
    /// (any kind when the list is empty; unknown labels pass).
    pub fn accepts(&self, acts_on: &[Kind], label: &str) -> bool {
        acts_on.is_empty() || self.kinds_of(label).is_none_or(|kinds| kinds.iter().any(|k| acts_on.contains(k)))
    }
}

/// The drawer a handle's label belongs to ("red drawer handle" -> "red drawer"): what a
/// drawer effect changes, and what memory's moved-box rule drops.
pub fn drawer_of(label: &str) -> String {
    let trimmed = label.trim();
    trimmed.strip_suffix(" handle").unwrap_or(trimmed).to_ascii_lowercase()
}
