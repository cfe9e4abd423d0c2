//! The evaluator: fine-grained feedback on the last failure, standing in for the paper's
//! VLM / human evaluator.
//!
//! `context` is free text describing what was attempted, typically the skill call
//! ("pick(red block)", "put red block in bowl", "open the drawer"). The evaluator looks for a
//! verb (pick/grasp/take, put/place/stack, open, close, push/press, wipe/clean) and the object
//! names it mentions, checks the outcome against the world, and says what went wrong, or
//! returns `None` when the attempt succeeded (or nothing is known to have failed).

use crate::scene::Category;
use crate::world::{Held, World};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Verb {
    Pick,
    Put,
    Open,
    Close,
    Press,
    Wipe,
}

fn verb_of(text: &str) -> Option<Verb> {
    let words: Vec<&str> = text.split(|c: char| !c.is_alphanumeric()).filter(|w| !w.is_empty()).collect();
    let has = |list: &[&str]| words.iter().any(|w| list.contains(w));
    if has(&["put", "place", "stack", "drop", "insert"]) {
        Some(Verb::Put)
    } else if has(&["pick", "grasp", "take", "grab", "lift"]) {
        Some(Verb::Pick)
    } else if has(&["open"]) {
        Some(Verb::Open)
    } else if has(&["close", "shut"]) {
        Some(Verb::Close)
    } else if has(&["push", "press", "pushbutton", "toggle"]) {
        Some(Verb::Press)
    } else if has(&["wipe", "clean"]) {
        Some(Verb::Wipe)
    } else {
        None
    }
}

impl World {
    /// Bodies mentioned in `text` (by name or id), in order of mention, each with every body
    /// sharing that name (two "red block"s are told apart by where they are, not by name).
    fn mentioned_groups(&self, text: &str) -> Vec<Vec<usize>> {
        self.mentioned(text)
            .into_iter()
            .map(|first| {
                let name = self.bodies[first].name.to_lowercase();
                let mut group = vec![first];
                group.extend(
                    (0..self.bodies.len()).filter(|&i| i != first && self.bodies[i].name.to_lowercase() == name),
                );
                group
            })
            .collect()
    }

    /// The member of `group` the latest event names (what the attempt just acted on), else
    /// the first.
    fn latest_of(&self, group: &[usize]) -> usize {
        let named = |id: &str| group.iter().copied().find(|&i| self.bodies[i].id == id);
        self.events
            .iter()
            .rev()
            .find_map(|e| match &e.kind {
                crate::state::EventKind::Placed { object, .. } | crate::state::EventKind::Picked { object, .. } => {
                    named(object)
                }
                crate::state::EventKind::HandleGrasped { drawer } => named(drawer),
                _ => None,
            })
            .unwrap_or(group[0])
    }

    /// Bodies mentioned in `text` (by name or id), in order of mention; longer names win.
    /// Where several share a name (a plate at every site), the one nearest the arm is meant.
    fn mentioned(&self, text: &str) -> Vec<usize> {
        let mut found: Vec<(usize, usize, usize)> = Vec::new();
        let mut nearest_first: Vec<usize> = (0..self.bodies.len()).collect();
        nearest_first.sort_by(|&a, &b| {
            let d = |i: usize| self.bodies[i].pos[0].hypot(self.bodies[i].pos[1]);
            d(a).total_cmp(&d(b))
        });
        for i in nearest_first {
            let b = &self.bodies[i];
            for key in [b.name.to_lowercase(), b.id.to_lowercase()] {
                if let Some(pos) = text.find(&key) {
                    found.push((pos, key.len(), i));
                    break;
                }
            }
        }
        found.sort_by_key(|&(p, l, _)| (p, std::cmp::Reverse(l)));
        let mut out: Vec<(usize, usize, usize)> = Vec::new();
        for f in found {
            if out.iter().all(|o| f.0 >= o.0 + o.1 || f.0 + f.1 <= o.0) {
                out.push(f);
            }
        }
        out.into_iter().map(|f| f.2).collect()
    }

    /// Where body `i` is, in words.
    fn whereabouts(&self, i: usize) -> String {
        let b = &self.bodies[i];
        if self.held_members().contains(&i) {
            return "is in the gripper".into();
        }
        let mut s = match (b.inside, b.rests_on) {
            (Some(c), Some(on)) if on != c => {
                format!("is inside '{}', resting on '{}'", self.bodies[c].name, self.bodies[on].name)
            }
            (Some(c), _) => format!("is inside '{}'", self.bodies[c].name),
            (None, Some(on)) => format!("rests on top of '{}'", self.bodies[on].name),
            (None, None) => "is on the table".into(),
        };
        if b.toppled {
            s = format!("toppled and {s}");
        }
        s
    }

    /// Feedback on the last attempt described by `context`; `None` when it succeeded.
    pub fn evaluate(&self, context: &str) -> Option<String> {
        let text = context.to_lowercase();
        let groups = self.mentioned_groups(&text);
        let objs: Vec<usize> = groups.iter().map(|g| self.latest_of(g)).collect();
        let failure = self.last_failure.clone();
        let Some(verb) = verb_of(&text) else {
            return failure;
        };
        let first = objs.first().copied();
        let held = match &self.held {
            Held::Object { body, .. } => Some(*body),
            _ => None,
        };
        match verb {
            Verb::Pick => {
                let Some(x) = first else { return failure };
                match held {
                    Some(h) if groups[0].contains(&h) => None,
                    Some(h) => Some(format!(
                        "the gripper is holding '{}', not '{}' (the box used belongs to '{}')",
                        self.bodies[h].name, self.bodies[x].name, self.bodies[h].name
                    )),
                    None => Some(failure.unwrap_or_else(|| {
                        format!("'{}' is not in the gripper; it {}", self.bodies[x].name, self.whereabouts(x))
                    })),
                }
            }
            Verb::Put => {
                let Some(x) = first else { return failure };
                let Some(&y) = objs.get(1) else {
                    return failure;
                };
                let wants_in = [" in ", " into ", " inside "].iter().any(|p| text.contains(p))
                    || (self.bodies[y].category.is_container() && !text.contains(" on "));
                let b = &self.bodies[x];
                // Any body of the destination's name will do: the box said which.
                let y = groups[1]
                    .iter()
                    .copied()
                    .find(|&c| if wants_in { b.inside == Some(c) } else { b.rests_on == Some(c) })
                    .unwrap_or(y);
                let ok = if wants_in { b.inside == Some(y) } else { b.rests_on == Some(y) && b.inside != Some(y) };
                if ok && !b.toppled {
                    return None;
                }
                let mut msg = format!(
                    "'{}' {}, not {} '{}'",
                    b.name,
                    self.whereabouts(x),
                    if wants_in { "inside" } else { "on" },
                    self.bodies[y].name
                );
                if wants_in && self.bodies[y].category == Category::Drawer && !self.bodies[y].drawer_is_open() {
                    msg.push_str("; the drawer is closed, so it can only go on top of it");
                }
                if let Some(f) = failure {
                    msg = format!("{msg}; {f}");
                }
                Some(msg)
            }
            Verb::Open | Verb::Close => {
                let Some(d) = objs.iter().copied().find(|&i| self.bodies[i].category == Category::Drawer) else {
                    return failure;
                };
                let b = &self.bodies[d];
                let m = b.drawer?;
                let frac = m.ext / m.travel;
                let done = if verb == Verb::Open { b.drawer_is_open() } else { frac <= 0.1 + 1e-9 };
                if done {
                    return None;
                }
                let mut msg = format!("'{}' is {:.0}% open", b.name, frac * 100.0);
                msg.push_str(if verb == Verb::Open {
                    " (open means at least 80%)"
                } else {
                    " (closed means at most 10%)"
                });
                let gripped =
                    self.events.iter().rev().take(12).any(
                        |e| matches!(&e.kind, crate::state::EventKind::HandleGrasped { drawer } if *drawer == b.id),
                    );
                if !gripped {
                    msg.push_str("; the gripper never held its handle");
                }
                if let Some(f) = failure {
                    msg = format!("{msg}; {f}");
                }
                Some(msg)
            }
            Verb::Press => failure,
            Verb::Wipe => {
                let stains: Vec<usize> =
                    groups.iter().flatten().copied().filter(|&i| self.bodies[i].category == Category::Stain).collect();
                let Some(&s) = stains
                    .iter()
                    .find(|&&i| self.bodies[i].stain.as_ref().is_some_and(|st| st.clean))
                    .or(stains.first())
                else {
                    return failure;
                };
                let st = self.bodies[s].stain.as_ref()?;
                if st.clean {
                    return None;
                }
                let mut msg = format!(
                    "'{}' is only {:.0}% wiped; at least 70% is needed",
                    self.bodies[s].name,
                    st.fraction() * 100.0
                );
                if let Some(f) = failure {
                    msg = format!("{msg}; {f}");
                }
                Some(msg)
            }
        }
    }

    /// The most recent failure note (refused move, collision, missed grasp, topple, ...),
    /// cleared by the next success.
    pub fn last_failure(&self) -> Option<&str> {
        self.last_failure.as_deref()
    }
}
