//! Goal predicates over the simulator's final state, and the checker that decides whether a
//! task was achieved. A task's success is judged here, never by what the planner claims: the
//! same predicates serve the oracle, later planners and the metrics.

use lightplanner_sim::{Category, EventKind, ObjectState, SceneState};
use serde::{Deserialize, Serialize};

/// One condition the final state must satisfy. Arguments are scene object ids; `"table"` is
/// accepted as the support of `on` and `above`. In a task file each predicate is an object
/// with exactly one key, e.g. `{"on": ["red_block", "blue_block"]}` or `{"holding": null}`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Predicate {
    /// `[a, b]`: `a` rests directly on top of `b` (not inside it); `b` may be `"table"`.
    On([String; 2]),
    /// `[a, container]`: `a` is inside the bowl, box or drawer (also when stacked in it).
    In([String; 2]),
    /// `[a, b]`: `a` is somewhere above `b` in a stack.
    Above([String; 2]),
    /// The gripper holds this object; `null`: it holds nothing (no object, no handle).
    Holding(Option<String>),
    /// The drawer is open (pulled out at least 80% of its travel).
    DrawerOpen(String),
    /// The drawer is closed (pulled out at most 10% of its travel).
    DrawerClosed(String),
    /// The button is pressed.
    ButtonPressed(String),
    /// The button is released (not pressed).
    ButtonReleased(String),
    /// The stain is clean (at least 70% of its area wiped).
    StainClean(String),
    /// The stain is still dirty (less than 70% wiped): a task that must leave it alone.
    StainDirty(String),
    /// The object was never moved: not grasped, carried, pushed, toppled or dropped.
    NotMoved(String),
    /// The object never fell over.
    NotToppled(String),
    /// `[a, site]`: mobile scenes: `a` is at that site (on its table, or carried by the base
    /// standing there).
    AtSite([String; 2]),
    /// Mobile scenes: the base is at this site.
    RobotAt(String),
}

impl Predicate {
    /// The predicate's key in a task file (`on`, `drawer_open`, ...).
    pub fn key(&self) -> &'static str {
        match self {
            Predicate::On(_) => "on",
            Predicate::In(_) => "in",
            Predicate::Above(_) => "above",
            Predicate::Holding(_) => "holding",
            Predicate::DrawerOpen(_) => "drawer_open",
            Predicate::DrawerClosed(_) => "drawer_closed",
            Predicate::ButtonPressed(_) => "button_pressed",
            Predicate::ButtonReleased(_) => "button_released",
            Predicate::StainClean(_) => "stain_clean",
            Predicate::StainDirty(_) => "stain_dirty",
            Predicate::NotMoved(_) => "not_moved",
            Predicate::NotToppled(_) => "not_toppled",
            Predicate::AtSite(_) => "at_site",
            Predicate::RobotAt(_) => "robot_at",
        }
    }

    /// Every object id the predicate names, each with the categories it must have (empty: any),
    /// so a task can be checked against its scene before anything runs. `"table"` is omitted.
    pub fn requirements(&self) -> Vec<(&str, &'static [Category])> {
        const CONTAINERS: &[Category] = &[Category::Bowl, Category::Box, Category::Drawer];
        let support = |b: &str| b != "table";
        match self {
            Predicate::On([a, b]) | Predicate::Above([a, b]) => {
                let mut out = vec![(a.as_str(), &[][..])];
                if support(b) {
                    out.push((b.as_str(), &[]));
                }
                out
            }
            Predicate::In([a, c]) => vec![(a.as_str(), &[]), (c.as_str(), CONTAINERS)],
            Predicate::Holding(Some(a)) | Predicate::NotToppled(a) | Predicate::NotMoved(a) => vec![(a.as_str(), &[])],
            Predicate::Holding(None) => vec![],
            Predicate::DrawerOpen(d) | Predicate::DrawerClosed(d) => vec![(d.as_str(), &[Category::Drawer])],
            Predicate::ButtonPressed(b) | Predicate::ButtonReleased(b) => vec![(b.as_str(), &[Category::Button])],
            Predicate::StainClean(s) | Predicate::StainDirty(s) => vec![(s.as_str(), &[Category::Stain])],
            Predicate::AtSite([a, _]) => vec![(a.as_str(), &[])],
            Predicate::RobotAt(_) => vec![],
        }
    }

    /// The site names the predicate refers to, checked against the scene's sites.
    pub fn sites(&self) -> Vec<&str> {
        match self {
            Predicate::AtSite([_, site]) | Predicate::RobotAt(site) => vec![site.as_str()],
            _ => vec![],
        }
    }
}

impl std::fmt::Display for Predicate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Predicate::On([a, b]) | Predicate::In([a, b]) | Predicate::Above([a, b]) | Predicate::AtSite([a, b]) => {
                write!(f, "{}({a}, {b})", self.key())
            }
            Predicate::Holding(None) => write!(f, "holding(nothing)"),
            Predicate::Holding(Some(a))
            | Predicate::DrawerOpen(a)
            | Predicate::DrawerClosed(a)
            | Predicate::ButtonPressed(a)
            | Predicate::ButtonReleased(a)
            | Predicate::StainClean(a)
            | Predicate::StainDirty(a)
            | Predicate::NotToppled(a)
            | Predicate::NotMoved(a)
            | Predicate::RobotAt(a) => write!(f, "{}({a})", self.key()),
        }
    }
}

/// The verdict on one predicate, with the fact that decided it (for people and for the
/// planner's feedback when a run is reviewed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    /// The predicate.
    pub predicate: Predicate,
    /// Whether it holds in the final state.
    pub holds: bool,
    /// A short reason, e.g. "red_block rests on the table".
    pub reason: String,
}

/// The verdict on a whole goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalReport {
    /// Every predicate in goal order.
    pub checks: Vec<Check>,
}

impl GoalReport {
    /// Whether every predicate holds.
    pub fn achieved(&self) -> bool {
        self.checks.iter().all(|c| c.holds)
    }

    /// The predicates that do not hold.
    pub fn failed(&self) -> impl Iterator<Item = &Check> {
        self.checks.iter().filter(|c| !c.holds)
    }
}

/// Evaluate every predicate of `goal` on `state`.
pub fn evaluate(goal: &[Predicate], state: &SceneState) -> GoalReport {
    GoalReport { checks: goal.iter().map(|p| check(p, state)).collect() }
}

/// Where an object is, in words: "held", "rests on the table", "rests on blue_block (inside bowl)".
fn whereabouts(o: &ObjectState) -> String {
    if o.held {
        return format!("{} is held", o.id);
    }
    let on = o.rests_on.as_deref().unwrap_or("the table");
    match &o.inside {
        Some(c) if Some(c.as_str()) != o.rests_on.as_deref() => format!("{} rests on {on} inside {c}", o.id),
        Some(c) => format!("{} is inside {c}", o.id),
        None => format!("{} rests on {on}", o.id),
    }
}

/// How the event log says `id` was moved, if it was (the first such event).
fn mover(state: &SceneState, id: &str) -> Option<&'static str> {
    state.events.iter().find_map(|e| match &e.kind {
        EventKind::Picked { object, carried } if object == id || carried.iter().any(|c| c == id) => Some("picked up"),
        EventKind::Pushed { object, .. } if object == id => Some("pushed"),
        EventKind::Toppled { object, .. } if object == id => Some("toppled"),
        EventKind::Dropped { object, .. } if object == id => Some("dropped"),
        _ => None,
    })
}

fn missing(id: &str) -> String {
    format!("there is no object '{id}' in the scene")
}

/// Evaluate one predicate on `state`.
pub fn check(predicate: &Predicate, state: &SceneState) -> Check {
    let (holds, reason) = match predicate {
        Predicate::On([a, b]) => match state.object(a) {
            Some(o) => (state.is_on(a, b), whereabouts(o)),
            None => (false, missing(a)),
        },
        Predicate::In([a, c]) => match state.object(a) {
            Some(o) => (state.is_in(a, c), whereabouts(o)),
            None => (false, missing(a)),
        },
        Predicate::Above([a, b]) => match state.object(a) {
            Some(o) => (state.is_above(a, b), whereabouts(o)),
            None => (false, missing(a)),
        },
        Predicate::Holding(want) => {
            let held = state.holding();
            let reason = match (held, &state.held_handle) {
                (Some(h), _) => format!("the gripper holds {h}"),
                (None, Some(d)) => format!("the gripper holds the handle of {d}"),
                (None, None) => "the gripper holds nothing".to_string(),
            };
            let holds = match want {
                Some(id) => held == Some(id.as_str()),
                None => held.is_none() && state.held_handle.is_none(),
            };
            (holds, reason)
        }
        Predicate::DrawerOpen(d) | Predicate::DrawerClosed(d) => {
            match state.object(d).and_then(|o| o.drawer.map(|m| (o, m))) {
                Some((o, m)) => {
                    let share = if m.travel > 0.0 { 100.0 * m.extension / m.travel } else { 0.0 };
                    let holds = if matches!(predicate, Predicate::DrawerOpen(_)) {
                        state.drawer_open(d)
                    } else {
                        state.drawer_closed(d)
                    };
                    (
                        holds,
                        format!(
                            "{} is pulled out {:.1} of {:.1} cm ({share:.0}%)",
                            o.id,
                            m.extension * 100.0,
                            m.travel * 100.0
                        ),
                    )
                }
                None => (false, format!("'{d}' is not a drawer of the scene")),
            }
        }
        Predicate::ButtonPressed(b) | Predicate::ButtonReleased(b) => match state.object(b).and_then(|o| o.pressed) {
            Some(pressed) => {
                let want = matches!(predicate, Predicate::ButtonPressed(_));
                (pressed == want, format!("{b} is {}", if pressed { "pressed" } else { "released" }))
            }
            None => (false, format!("'{b}' is not a button of the scene")),
        },
        Predicate::StainClean(s) => match state.object(s).and_then(|o| o.wiped_fraction) {
            Some(fraction) => (state.stain_clean(s), format!("{s} is {:.0}% wiped (clean at 70%)", fraction * 100.0)),
            None => (false, format!("'{s}' is not a stain of the scene")),
        },
        Predicate::StainDirty(s) => match state.object(s).and_then(|o| o.wiped_fraction) {
            Some(fraction) => (!state.stain_clean(s), format!("{s} is {:.0}% wiped (clean at 70%)", fraction * 100.0)),
            None => (false, format!("'{s}' is not a stain of the scene")),
        },
        Predicate::NotMoved(a) => match state.object(a) {
            Some(_) => match mover(state, a) {
                Some(how) => (false, format!("{a} was {how}")),
                None => (true, format!("{a} stayed where it was")),
            },
            None => (false, missing(a)),
        },
        Predicate::NotToppled(a) => match state.object(a) {
            Some(o) => (!o.toppled, format!("{a} {}", if o.toppled { "toppled" } else { "stayed upright" })),
            None => (false, missing(a)),
        },
        Predicate::AtSite([a, site]) => match state.object(a) {
            Some(o) => {
                let at = o.site.as_deref().unwrap_or("no site");
                (state.at_site(a, site), format!("{a} is at {at}"))
            }
            None => (false, missing(a)),
        },
        Predicate::RobotAt(site) => {
            let at = state.base_site.as_deref().unwrap_or("no site");
            (state.base_site.as_deref() == Some(site.as_str()), format!("the base is at {at}"))
        }
    };
    Check { predicate: predicate.clone(), holds, reason }
}
