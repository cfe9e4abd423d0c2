//! Feasibility: whether a valid call can run now. A skill's annotations say what kind of
//! object its box may show and what must hold first; the host knows what the gripper holds (it
//! asks the arm), which drawers its calls opened or closed, and what each detected box shows
//! (the labels of the detections so far, through the profile's kind map). A call that cannot
//! run is refused before anything moves, with the reason and the skills that are feasible now;
//! the step grammar offers only calls this check allows (SayCan's affordance filter, applied
//! inside constrained decoding).

use crate::annotation::{Annotated, Annotations, Condition, Effect, KindMap, Role};
use crate::schema::DetectionSource;
use serde_json::Value;
use std::collections::BTreeMap;

/// What the host keeps between the calls of one robot.
#[derive(Debug, Clone, Default)]
pub struct Tracked {
    /// Every box a detection returned, with its label (newest last).
    pub detections: Vec<([f64; 4], String)>,
    /// Drawers a call opened (`true`) or closed (`false`), by drawer name.
    pub drawers: BTreeMap<String, bool>,
    /// The object the gripper took, as the call that took it named it.
    pub held_label: Option<String>,
}

/// The state a feasibility verdict is taken in: the annotations, the kind map, the gripper as
/// the arm reports it (`None`: unknown, e.g. no arm) and what the host tracked.
#[derive(Debug, Clone)]
pub struct Feasibility {
    /// Every skill's annotations.
    pub annotated: Annotated,
    /// The profile's label words -> kinds.
    pub kinds: KindMap,
    /// Whether the gripper holds something.
    pub holding: Option<bool>,
    /// What the host tracked.
    pub tracked: Tracked,
}

pub use crate::annotation::drawer_of;

impl Feasibility {
    /// Whether `skill` may run now on the object labelled `label` (the detection its box came
    /// from; `None`: no box, or a box no detection returned). `Err` says why not.
    pub fn allows(&self, skill: &str, label: Option<&str>) -> Result<(), String> {
        let Some(annotations) = self.annotated.of(skill) else { return Ok(()) };
        for condition in &annotations.requires {
            self.holds(skill, *condition, label)?;
        }
        if let Some(label) = label
            && !self.kinds.accepts(&annotations.acts_on, label)
        {
            let wanted: Vec<&str> = annotations.acts_on.iter().map(|k| k.as_str()).collect();
            let is: Vec<&str> = self.kinds.kinds_of(label).unwrap_or_default().iter().map(|k| k.as_str()).collect();
            return Err(format!(
                "{skill} acts on a {} object, and the {label} is {}",
                wanted.join(" or "),
                is.join(" and ")
            ));
        }
        Ok(())
    }

    fn holds(&self, skill: &str, condition: Condition, label: Option<&str>) -> Result<(), String> {
        let held = || self.tracked.held_label.clone().unwrap_or_else(|| "an object".into());
        let drawer = label.map(drawer_of);
        let drawer_open = drawer.as_ref().and_then(|d| self.tracked.drawers.get(d)).copied();
        match condition {
            Condition::HandEmpty if self.holding == Some(true) => {
                Err(format!("{skill} needs an empty gripper, and it holds {}; put that down first", held()))
            }
            Condition::Holding if self.holding == Some(false) => {
                Err(format!("{skill} needs an object in the gripper, and it holds nothing; pick one first"))
            }
            Condition::DrawerClosed if drawer_open == Some(true) => {
                Err(format!("the {} is already open", drawer.unwrap_or_default()))
            }
            Condition::DrawerOpen if drawer_open == Some(false) => {
                Err(format!("the {} is already closed", drawer.unwrap_or_default()))
            }
            _ => Ok(()),
        }
    }

    /// The skills whose preconditions hold now, by name: what the refusal feedback offers.
    pub fn feasible_now(&self) -> Vec<String> {
        self.annotated.0.keys().filter(|name| self.allows(name, None).is_ok()).cloned().collect()
    }

    /// The label of the detection that returned exactly `bbox`, newest first.
    pub fn label_of(&self, bbox: &[f64; 4]) -> Option<&str> {
        self.tracked.detections.iter().rev().find(|(b, _)| b == bbox).map(|(_, l)| l.as_str())
    }

    /// The verdict on a call of `skill` with `args`: its box (the first detection-sourced
    /// argument) names the object it acts on.
    pub fn check_call(&self, skill: &str, args: &Value, sources: &[DetectionSource]) -> Result<(), String> {
        let label = sources.first().and_then(|s| box_of(args, &s.field)).and_then(|b| self.label_of(&b));
        self.allows(skill, label).map_err(|why| {
            format!("Refused: {why}. Nothing was executed. Feasible now: {}.", self.feasible_now().join(", "))
        })
    }
}

/// The four numbers of `args[field]`, when they are four numbers.
pub fn box_of(args: &Value, field: &str) -> Option<[f64; 4]> {
    let items = args.get(field)?.as_array()?;
    if items.len() != 4 {
        return None;
    }
    let mut out = [0.0; 4];
    for (slot, v) in out.iter_mut().zip(items) {
        *slot = v.as_f64()?;
    }
    Some(out)
}

impl Tracked {
    /// Remember what a successful call of `skill` changed: a detection's boxes and labels, a
    /// drawer opened or closed, what the gripper took (`now_holding`: as the arm reports it).
    pub fn record(
        &mut self,
        annotations: Option<&Annotations>,
        args: &Value,
        result: Option<&Value>,
        label: Option<&str>,
        now_holding: Option<bool>,
    ) {
        let Some(annotations) = annotations else { return };
        if annotations.role == Role::Detection {
            for d in result.and_then(Value::as_array).into_iter().flatten() {
                let label = d.get("label").and_then(Value::as_str);
                if let (Some(label), Some(b)) = (label, box_of(d, "box")) {
                    self.detections.push((b, label.to_string()));
                }
            }
            // Bounded: the newest boxes are the ones a planner copies.
            let excess = self.detections.len().saturating_sub(256);
            self.detections.drain(..excess);
        }
        for effect in &annotations.effects {
            if let Some(drawer) = label.map(drawer_of) {
                self.drawers.insert(drawer, *effect == Effect::DrawerOpen);
            }
        }
        // A call that needs an empty hand and leaves it holding took something new: its name
        // replaces whatever an earlier failed put left behind. The detection's label comes
        // first ("yellow block" for a pick that called it "block"): it is what the box shows.
        let took = annotations.requires.contains(&Condition::HandEmpty);
        match now_holding {
            Some(false) => self.held_label = None,
            Some(true) if took || self.held_label.is_none() => {
                let named =
                    crate::schema::OBJECT_ARGUMENTS[..2].iter().find_map(|k| args.get(*k).and_then(Value::as_str));
                self.held_label = label.or(named).map(str::to_string);
            }
            _ => {}
        }
    }
}
