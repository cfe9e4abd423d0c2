//! Judging one episode the way the paper counts: success (SR) and the completed share of the
//! action chain before the first failure (CR), decided from the simulator's event log and the
//! task's reference plan — never from what the planner claims.
//!
//! The rules (also in `docs/results.md`):
//! - The chain is the reference plan without its finishing step (`taskFinish`); its steps are the subgoals, in order.
//!   A detection subgoal is reached by a detection whose query names the same thing, or
//!   implicitly when the action after it is reached (the planner may reuse earlier boxes). An
//!   action subgoal is reached by the simulator event that proves it: `Picked` the target,
//!   `Placed` the held object on or in the target, `DrawerOpened`, `DrawerClosed`,
//!   `ButtonToggled`, `StainCleaned`; a skill the simulator logs nothing for is reached by a
//!   successful call.
//! - A *failure* is a wrong or failed physical action: an executed arm skill that reports
//!   failure, a missed grasp, a topple, a drop, a slipped drawer handle, a collision, grasping
//!   an object the plan never picks, or releasing an object somewhere the plan never puts it;
//!   or the episode ending without the goal (`taskFinish` too early, the step budget, too many
//!   invalid replies, no reply).
//! - Not failures (counted apart): a rejected invalid action (it never ran), a retry, a
//!   detection that found nothing.
//! - SR: no failure and the goal holds after `taskFinish`. CR: 1 for a success, else the
//!   number of subgoals reached in order before the first failure over the chain length.

use crate::annotation::Role;
use crate::goal::GoalReport;
use crate::planner::EndReason;
use crate::task::{PlanStep, Task};
use lightplanner_sim::EventKind;
use serde::{Deserialize, Serialize};

/// One executed step, as the judge sees it.
#[derive(Debug, Clone)]
pub struct ExecutedStep {
    /// Planner step number.
    pub step: usize,
    /// Skill called.
    pub skill: String,
    /// The role its pack declares for it.
    pub role: Role,
    /// The detection query, for detections.
    pub query: Option<String>,
    /// Whether the skill reported success.
    pub success: bool,
    /// Simulator events the call caused.
    pub events: Vec<EventKind>,
}

/// The first failure of an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    /// Planner step (for an ending without the goal: the last step).
    pub step: usize,
    /// What went wrong, e.g. `wrong-object`, `failed-action`, `early-finish`, `step-limit`.
    pub kind: String,
    /// Detail for people.
    pub detail: String,
}

/// The judge's verdict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// SR: goal met with no failure.
    pub success: bool,
    /// Subgoals reached in order before the first failure.
    pub completed: usize,
    /// The chain length.
    pub length: usize,
    /// CR in [0, 1].
    pub completion_rate: f64,
    /// The first failure, if any.
    pub failure: Option<Failure>,
}

/// Something a step achieved, in subgoal terms.
#[derive(Debug, Clone, PartialEq)]
enum Achievement {
    Detected(String),
    Picked(String),
    Placed { object: String, on: Option<String>, inside: Option<String> },
    Opened(String),
    Closed(String),
    Toggled(String),
    Cleaned(String),
    Called(String),
}

fn same_query(a: &str, b: &str) -> bool {
    let norm = |s: &str| s.trim().to_ascii_lowercase().trim_end_matches('s').to_string();
    let (a, b) = (norm(a), norm(b));
    !a.is_empty() && !b.is_empty() && (a.contains(&b) || b.contains(&a))
}

/// Whether `achievement` reaches the subgoal `step`.
fn reaches(step: &PlanStep, achievement: &Achievement) -> bool {
    let target = step.target.as_deref();
    match (step.skill.as_str(), achievement) {
        (_, Achievement::Detected(q)) if step.is_detection() => {
            step.object.as_deref().is_some_and(|o| same_query(o, q))
        }
        ("pick", Achievement::Picked(o)) => target == Some(o.as_str()),
        ("put", Achievement::Placed { object, on, inside }) => {
            step.holding.as_deref() == Some(object.as_str()) && (on.as_deref() == target || inside.as_deref() == target)
        }
        ("open", Achievement::Opened(d)) => target == Some(d.as_str()),
        ("close", Achievement::Closed(d)) => target == Some(d.as_str()),
        ("pushButton", Achievement::Toggled(b)) => target == Some(b.as_str()),
        ("wipe", Achievement::Cleaned(s)) => target == Some(s.as_str()),
        (skill, Achievement::Called(name)) => skill == name,
        _ => false,
    }
}

/// Skills whose effect the simulator logs (their subgoal needs the event, not only success).
fn logged(skill: &str) -> bool {
    matches!(skill, "pick" | "put" | "open" | "close" | "pushButton" | "wipe")
}

/// What the step achieved, and the failure it caused, if any.
fn assess(task: &Task, s: &ExecutedStep) -> (Vec<Achievement>, Option<(String, String)>) {
    let plan = &task.spec.plan;
    let mut out = Vec::new();
    let mut failure = None;
    let mut fail = |kind: &str, detail: String| {
        failure.get_or_insert((kind.to_string(), detail));
    };
    if s.role == Role::Detection {
        if s.success
            && let Some(q) = &s.query
        {
            out.push(Achievement::Detected(q.clone()));
        }
    } else if s.role.moves() && !s.success {
        fail("failed-action", format!("{} reported failure", s.skill));
    } else if s.success && !logged(&s.skill) && s.role.counts() {
        out.push(Achievement::Called(s.skill.clone()));
    }
    for event in &s.events {
        match event {
            EventKind::Picked { object, .. } => {
                if !plan.iter().any(|p| p.skill == "pick" && p.target.as_deref() == Some(object)) {
                    fail("wrong-object", format!("grasped {object}, which the task never picks"));
                }
                out.push(Achievement::Picked(object.clone()));
            }
            EventKind::Placed { object, on, inside } => {
                let planned = plan.iter().any(|p| {
                    p.skill == "put"
                        && p.holding.as_deref() == Some(object)
                        && (p.target.as_deref() == on.as_deref() || p.target.as_deref() == inside.as_deref())
                });
                if !planned {
                    let place = inside.as_deref().or(on.as_deref()).unwrap_or("the table");
                    fail("wrong-placement", format!("released {object} on/in {place}, which the task never asks"));
                }
                out.push(Achievement::Placed { object: object.clone(), on: on.clone(), inside: inside.clone() });
            }
            EventKind::GraspMissed { .. } => fail("missed-grasp", "the gripper closed on nothing".into()),
            EventKind::Toppled { object, .. } => fail("topple", format!("{object} fell over")),
            EventKind::Dropped { object, height } => fail("drop", format!("{object} fell {height:.2} m")),
            EventKind::HandleSlipped { drawer } => fail("handle-slipped", format!("{drawer}'s handle slipped")),
            EventKind::Collision { with, .. } => fail("collision", format!("the arm hit {with}")),
            EventKind::Pushed { object, .. } if !plan.iter().any(|p| p.skill == "push") => {
                fail("unplanned-push", format!("slid {object} across the table, which the task never asks"))
            }
            EventKind::DrawerOpened { drawer } => out.push(Achievement::Opened(drawer.clone())),
            EventKind::DrawerClosed { drawer } => out.push(Achievement::Closed(drawer.clone())),
            EventKind::ButtonToggled { button, .. } => out.push(Achievement::Toggled(button.clone())),
            EventKind::StainCleaned { stain } => out.push(Achievement::Cleaned(stain.clone())),
            _ => {}
        }
    }
    (out, failure)
}

/// Judge an episode of `task`: its executed steps in order, why it ended, and the goal report.
pub fn judge(task: &Task, steps: &[ExecutedStep], end: EndReason, goal: Option<&GoalReport>) -> Verdict {
    let chain: Vec<&PlanStep> = task.spec.plan.iter().filter(|p| p.counts()).collect();
    let goal_met = goal.is_none_or(GoalReport::achieved);
    let mut reached = 0;
    let mut failure = None;
    for s in steps {
        let (achievements, failed) = assess(task, s);
        let failed = failed.or_else(|| {
            (s.role == Role::Finish && s.success && !goal_met)
                .then(|| ("early-finish".to_string(), format!("{} was called before the goal held", s.skill)))
        });
        if let Some((kind, detail)) = failed {
            failure = Some(Failure { step: s.step, kind, detail });
            break;
        }
        for a in &achievements {
            // A detection reaches only the next subgoal; an action may skip detections before it.
            let mut j = reached;
            if !matches!(a, Achievement::Detected(_)) {
                while j < chain.len() && chain[j].is_detection() && !reaches(chain[j], a) {
                    j += 1;
                }
            }
            if j < chain.len() && reaches(chain[j], a) {
                reached = j + 1;
            }
        }
    }
    if failure.is_none() && end != EndReason::Finished {
        let kind = match end {
            EndReason::StepLimit => "step-limit",
            EndReason::InvalidReplies => "invalid-replies",
            EndReason::ModelError => "model-error",
            EndReason::Stopped => "stopped",
            EndReason::EStopped => "e-stopped",
            EndReason::Finished => unreachable!(),
        };
        let last = steps.last().map_or(0, |s| s.step);
        failure = Some(Failure { step: last, kind: kind.into(), detail: "the episode ended without the goal".into() });
    }
    let success = failure.is_none() && end == EndReason::Finished && goal_met;
    let length = chain.len();
    let completed = if success { length } else { reached.min(length) };
    let completion_rate = if length == 0 { f64::from(u8::from(success)) } else { completed as f64 / length as f64 };
    Verdict { success, completed, length, completion_rate, failure }
}
