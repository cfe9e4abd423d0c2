//! Serializable world state and the physical event log, with the predicates goal checkers use.

use serde::{Deserialize, Serialize};

use crate::arm::{GripState, Pose};
use crate::scene::{Category, Shape};

/// What happened, physically. Ids are scene object ids.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventKind {
    /// The gripper closed on an object; it now moves with the tool (with anything on it).
    Picked {
        /// Grasped object.
        object: String,
        /// Objects resting on it that come along.
        carried: Vec<String>,
    },
    /// The gripper closed on nothing.
    GraspMissed {
        /// Nearest graspable object, if any within 10 cm.
        nearest: Option<String>,
        /// Distance from the grasp point to it, metres.
        distance: Option<f64>,
    },
    /// A released object came to rest.
    Placed {
        /// Released object.
        object: String,
        /// Object it rests on; `None` = the table.
        on: Option<String>,
        /// Container it is inside.
        inside: Option<String>,
    },
    /// A released object fell over next to its support.
    Toppled {
        /// The object.
        object: String,
        /// What it was released onto.
        from: Option<String>,
    },
    /// A released object fell more than 10 cm before landing.
    Dropped {
        /// The object.
        object: String,
        /// Fall height, metres.
        height: f64,
    },
    /// The gripper closed on a drawer handle.
    HandleGrasped {
        /// Drawer id.
        drawer: String,
    },
    /// The handle slipped out of the fingers (a move across the drawer's axis).
    HandleSlipped {
        /// Drawer id.
        drawer: String,
    },
    /// A drawer slid.
    DrawerMoved {
        /// Drawer id.
        drawer: String,
        /// Extension before, metres.
        from: f64,
        /// Extension after, metres.
        to: f64,
    },
    /// A drawer reached 80% of its travel.
    DrawerOpened {
        /// Drawer id.
        drawer: String,
    },
    /// A drawer was pushed back to at most 10% of its travel.
    DrawerClosed {
        /// Drawer id.
        drawer: String,
    },
    /// A button toggled.
    ButtonToggled {
        /// Button id.
        button: String,
        /// New state.
        pressed: bool,
    },
    /// A stain's wiped area reached 70%.
    StainCleaned {
        /// Stain id.
        stain: String,
    },
    /// The closed gripper slid a block across the table.
    Pushed {
        /// The block.
        object: String,
        /// Its centre before, (x, y) metres.
        from: [f64; 2],
        /// Its centre after.
        to: [f64; 2],
    },
    /// The mobile base drove to a site and docked there.
    Navigated {
        /// The site it left, if it was at one.
        from: Option<String>,
        /// The site it docked at.
        to: String,
    },
    /// The mobile base moved along the current table to bring a target to the arm.
    Approached {
        /// The site.
        site: String,
        /// Where the base now stands from its docking position, (forward, left) metres.
        offset: [f64; 2],
    },
    /// The base followed a person to the site they walked to.
    Followed {
        /// The person's id.
        person: String,
        /// The site where they stopped.
        to: String,
    },
    /// A move stopped on contact with an obstacle (the move returned an error).
    Collision {
        /// What was hit (object id, or "table").
        with: String,
        /// Tool tip where the arm stopped.
        at: [f64; 3],
    },
}

/// One entry of the event log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Position in the log, from 0.
    pub seq: usize,
    /// Simulated motion time when it happened, seconds.
    pub time_s: f64,
    /// What happened.
    #[serde(flatten)]
    pub kind: EventKind,
}

/// Drawer state in [`ObjectState`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DrawerState {
    /// How far the drawer is pulled out, metres.
    pub extension: f64,
    /// Maximum extension, metres.
    pub travel: f64,
    /// Extended at least 80% of travel.
    pub open: bool,
}

/// One object's final state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectState {
    /// Scene id.
    pub id: String,
    /// Name (detection label).
    pub name: String,
    /// Kind.
    pub category: Category,
    /// Colour as written in the scene.
    pub color: String,
    /// Solid dimensions.
    pub shape: Shape,
    /// Bottom centre [x, y, z], metres.
    pub position: [f64; 3],
    /// Rotation about z, radians.
    pub yaw: f64,
    /// Id of the object it rests on directly; `None` = the table (or held).
    pub rests_on: Option<String>,
    /// Id of the container it is inside (also when resting on something inside it).
    pub inside: Option<String>,
    /// Whether it is in the gripper (directly or carried on the grasped object).
    pub held: bool,
    /// Whether it fell over.
    pub toppled: bool,
    /// Drawer only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drawer: Option<DrawerState>,
    /// Button only: pressed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pressed: Option<bool>,
    /// Stain only: clean (at least 70% wiped).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clean: Option<bool>,
    /// Stain only: fraction of its area wiped.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wiped_fraction: Option<f64>,
    /// Mobile scenes: the site whose table the object is at (also when held: where the base is).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub site: Option<String>,
    /// Person only: face id.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub face_id: Option<String>,
}

/// Snapshot of the whole world: what goal checkers and metrics read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneState {
    /// Scene name.
    pub scene: String,
    /// Trial seed.
    pub seed: u64,
    /// Every object.
    pub objects: Vec<ObjectState>,
    /// Id of the directly grasped object.
    pub held: Option<String>,
    /// Id of the drawer whose handle is gripped.
    pub held_handle: Option<String>,
    /// Gripper.
    pub gripper: GripState,
    /// Tool pose.
    pub arm: Pose,
    /// Simulated motion time so far, seconds.
    pub motion_time_s: f64,
    /// Physical event log.
    pub events: Vec<Event>,
    /// Mobile scenes: the site the base is at.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_site: Option<String>,
}

impl SceneState {
    /// Whether object `a` is at site `site` (on its table, or carried by the base there).
    pub fn at_site(&self, a: &str, site: &str) -> bool {
        self.object(a).is_some_and(|o| o.site.as_deref() == Some(site))
    }

    /// The object with this id, or else with this exact name (case-insensitive).
    pub fn object(&self, key: &str) -> Option<&ObjectState> {
        self.objects
            .iter()
            .find(|o| o.id == key)
            .or_else(|| self.objects.iter().find(|o| o.name.eq_ignore_ascii_case(key)))
    }

    fn id_of(&self, key: &str) -> Option<&str> {
        self.object(key).map(|o| o.id.as_str())
    }

    /// Whether `a` rests directly on top of `b` (not inside it). `b` may be "table".
    pub fn is_on(&self, a: &str, b: &str) -> bool {
        let Some(a) = self.object(a) else {
            return false;
        };
        if a.held {
            return false;
        }
        if b.eq_ignore_ascii_case("table") {
            return a.rests_on.is_none();
        }
        let Some(b) = self.id_of(b) else { return false };
        a.rests_on.as_deref() == Some(b) && a.inside.as_deref() != Some(b)
    }

    /// Whether `a` is somewhere above `b` in a stack (on it, or on something on it...).
    pub fn is_above(&self, a: &str, b: &str) -> bool {
        let Some(b) = self.id_of(b) else { return false };
        let mut cur = self.object(a);
        for _ in 0..self.objects.len() {
            let Some(o) = cur else { return false };
            if o.held {
                return false;
            }
            match o.rests_on.as_deref() {
                Some(s) if s == b => return true,
                Some(s) => cur = self.object(s),
                None => return false,
            }
        }
        false
    }

    /// Whether `a` is inside `container` (a bowl, box or drawer).
    pub fn is_in(&self, a: &str, container: &str) -> bool {
        let (Some(a), Some(c)) = (self.object(a), self.id_of(container)) else {
            return false;
        };
        !a.held && a.inside.as_deref() == Some(c)
    }

    /// Id of the grasped object, if any.
    pub fn holding(&self) -> Option<&str> {
        self.held.as_deref()
    }

    /// Whether the drawer is open (false for unknown ids and non-drawers).
    pub fn drawer_open(&self, id: &str) -> bool {
        self.object(id).and_then(|o| o.drawer).is_some_and(|d| d.open)
    }

    /// Whether the drawer is closed (extended at most 10% of travel).
    pub fn drawer_closed(&self, id: &str) -> bool {
        self.object(id).and_then(|o| o.drawer).is_some_and(|d| d.extension <= 0.1 * d.travel + 1e-9)
    }

    /// Whether the button is pressed (false for unknown ids).
    pub fn button_pressed(&self, id: &str) -> bool {
        self.object(id).and_then(|o| o.pressed).unwrap_or(false)
    }

    /// Whether the stain is clean (false for unknown ids).
    pub fn stain_clean(&self, id: &str) -> bool {
        self.object(id).and_then(|o| o.clean).unwrap_or(false)
    }

    /// Whether `a` toppled at some point.
    pub fn toppled(&self, a: &str) -> bool {
        self.object(a).is_some_and(|o| o.toppled)
    }

    /// Number of events of the given kind name (the serde tag, e.g. "picked", "toppled").
    pub fn count_events(&self, kind: &str) -> usize {
        self.events.iter().filter(|e| event_name(&e.kind) == kind).count()
    }
}

/// The serde tag of an event kind ("picked", "placed", ...).
pub fn event_name(kind: &EventKind) -> &'static str {
    match kind {
        EventKind::Picked { .. } => "picked",
        EventKind::GraspMissed { .. } => "grasp_missed",
        EventKind::Placed { .. } => "placed",
        EventKind::Toppled { .. } => "toppled",
        EventKind::Dropped { .. } => "dropped",
        EventKind::HandleGrasped { .. } => "handle_grasped",
        EventKind::HandleSlipped { .. } => "handle_slipped",
        EventKind::DrawerMoved { .. } => "drawer_moved",
        EventKind::DrawerOpened { .. } => "drawer_opened",
        EventKind::DrawerClosed { .. } => "drawer_closed",
        EventKind::ButtonToggled { .. } => "button_toggled",
        EventKind::StainCleaned { .. } => "stain_cleaned",
        EventKind::Pushed { .. } => "pushed",
        EventKind::Navigated { .. } => "navigated",
        EventKind::Approached { .. } => "approached",
        EventKind::Followed { .. } => "followed",
        EventKind::Collision { .. } => "collision",
    }
}
