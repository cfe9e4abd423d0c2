//! The loop guards: calls the step grammar leaves out because making them again cannot show
//! or do anything new (nothing moved since). The planner applies them to each step's grammar;
//! the dataset writer ends an episode whose oracle would need a call they refuse, so no worked
//! example shows a step a constrained model cannot write. The detection queries refused are
//! `crate::queries::refused_queries` (the oracle passes over them too, below the planner).

use crate::memory::StepRecord;

/// The skill the last two steps called with the same arguments and the same result status: a
/// third such call in a row cannot do anything new (nothing moved in between), so the step
/// grammar leaves that skill out for one step. The 1.5B detected "block" 17 times in a row on a
/// drawer task, asked 13 times in a row for a block nothing showed, wiped one stain 9 times and
/// pressed one button 7 times. Two in a row stay allowed: a noisy detection may miss an object
/// once, a grasp may slip.
fn repeated_call(records: &[StepRecord]) -> Option<String> {
    let [.., a, b] = records else { return None };
    let same = a.executed
        && b.executed
        && a.outcome.is_success() == b.outcome.is_success()
        && a.action.as_ref().map(|x| (&x.name, &x.arguments)) == b.action.as_ref().map(|x| (&x.name, &x.arguments));
    b.skill().filter(|_| same).map(str::to_string)
}

/// The skill and arguments of the last call that acted on an object without taking it (a
/// press, a wipe, an open), when it succeeded and only detections ran since: the same call on
/// the same object cannot do anything new, so the step grammar does not offer that skill on
/// that object until another call runs. The 1.5B pressed the red button, detected the green
/// block twice and pressed the button again, four times over (`press-then-green-on-blue`,
/// eval-results/745a0c0).
pub(super) fn repeated_effect<'r>(
    records: &'r [StepRecord],
    is_detection: &dyn Fn(&str) -> bool,
) -> Option<(&'r str, &'r serde_json::Value)> {
    let last = records.iter().rev().filter(|r| r.executed).find(|r| r.skill().is_some_and(|s| !is_detection(s)))?;
    let skill = last.skill()?;
    (last.outcome.is_success() && last.moved.took.is_none()).then(|| (skill, last.arguments()))
}

/// The skill the step grammar leaves out for one step because calling it again cannot do
/// anything new: a third identical call in a row. The planner's loop guard, with
/// [`refused_queries`]; the dataset writer ends an episode whose oracle would need a call
/// either refuses.
pub fn looping_skill(records: &[StepRecord]) -> Option<String> {
    repeated_call(records)
}
