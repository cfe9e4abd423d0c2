//! The loop guards: calls the step grammar leaves out because making them again cannot show
//! or do anything new (nothing moved since). The planner applies them to each step's grammar;
//! the dataset writer ends an episode whose oracle would need a call they refuse, so no worked
//! example shows a step a constrained model cannot write.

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

/// The successful detections whose every box still holds, newest first: those since the last
/// call that could have moved anything seen, but a look that found what a put since moved.
/// A pick that took what it picked moves only the object now held, whose box memory drops; a
/// press or a wipe moves nothing ([`crate::memory::Moved::still`]); a put moves the object it
/// put down and the block it put it on, nothing else. After a wipe the 1.5B looked again for
/// the button, the stain and the green block it had just found, seven looks before its press
/// (`wipe-press-green-on-blue`); after putting a block in the box it looked for the bowl, the
/// box and the plate again (`nearest-plate-in-box-largest-in-bowl`, eval-results/19f8608).
fn looks_since_move<'r>(records: &'r [StepRecord], is_detection: &dyn Fn(&str) -> bool) -> Vec<&'r StepRecord> {
    let mut fresh = Vec::new();
    // The names of what the puts after the look at hand moved.
    let mut moved: Vec<&str> = Vec::new();
    for record in records.iter().rev().filter(|r| r.executed) {
        let succeeded = record.outcome.is_success();
        if record.skill().is_some_and(is_detection) {
            if succeeded && !shows_any(record, &moved) {
                fresh.push(record);
            }
        } else if succeeded && (record.moved.took.is_some() || record.moved.still) {
            continue;
        } else if let Some(held) =
            record.arguments().get(crate::schema::HELD_ARGUMENT).and_then(serde_json::Value::as_str)
            && succeeded
            && record.moved.drawer.is_none()
        {
            moved.push(held);
            if record.moved.covered.is_some() {
                moved.extend(place_of(record));
            }
        } else {
            break;
        }
    }
    fresh
}

/// The name of the place a put named (its object argument other than the held one).
fn place_of(record: &StepRecord) -> Option<&str> {
    let arguments = record.arguments();
    crate::schema::OBJECT_ARGUMENTS
        .iter()
        .filter(|field| **field != crate::schema::HELD_ARGUMENT)
        .find_map(|field| arguments.get(*field))
        .and_then(serde_json::Value::as_str)
}

/// Whether a look asked for or found one of the `moved` objects: by its name, or by its kind
/// when a call named it by its kind alone ("block").
fn shows_any(look: &StepRecord, moved: &[&str]) -> bool {
    let found = look.outcome.result.as_ref().and_then(serde_json::Value::as_array).into_iter().flatten();
    let labels = found.filter_map(|d| d.get("label").and_then(serde_json::Value::as_str));
    let names = |label: &str, name: &str| {
        label.eq_ignore_ascii_case(name) || crate::reasoning::class_of(label).eq_ignore_ascii_case(name)
    };
    query_of(look).into_iter().chain(labels).any(|label| moved.iter().any(|name| names(label, name)))
}

/// The query a detection was asked.
fn query_of(record: &StepRecord) -> Option<&str> {
    crate::schema::first_object_name(record.arguments())
}

/// The detection skill and the queries the step grammar refuses now: the object the gripper
/// holds, and for each look whose boxes still hold ([`looks_since_move`]) its query, if it
/// found something, and every label found (asking for them again shows
/// the same), and in the grammar any query starting with one of them; any other stays
/// offered. On seven medium tasks the 1.5B asked 64 detections, 13 of them the one it had
/// just asked and 20 for what a look since the last move had found (eval-results/ab6a09d).
///
/// A kind the instruction compares (`compared`, [`crate::queries::compared_kinds`]) stays
/// offered as a query while those looks found fewer than two objects of it: a comparison needs
/// two. A noisy look found only the blue block of two, the press after it no longer made
/// "block" new, and the 1.5B took the blue block as "the smaller block"
/// (`press-then-smaller-on-larger`).
pub fn refused_queries(
    records: &[StepRecord],
    is_detection: &dyn Fn(&str) -> bool,
    compared: &[String],
) -> Option<(String, Vec<String>)> {
    let looks = looks_since_move(records, is_detection);
    let any_look = || records.iter().rev().filter(|r| r.executed).find(|r| r.skill().is_some_and(is_detection));
    let skill = looks.first().copied().or_else(any_look)?.skill()?.to_string();
    // The object in the gripper: no look shows it where it lies (holding the blue block, the
    // 1.5B asked for "blue block" twice and found nothing, `green-in-box-blue-in-bowl`,
    // eval-results/f7df28e+put-places/q15-long-bound).
    let mut refused: Vec<String> = held(records).map(str::to_string).into_iter().collect();
    let mut found_labels: Vec<&str> = Vec::new();
    for look in looks.iter().rev().filter(|l| l.skill() == Some(skill.as_str())) {
        let found = look.outcome.result.as_ref().and_then(serde_json::Value::as_array).into_iter().flatten();
        let labels: Vec<&str> = found.filter_map(|d| d.get("label").and_then(serde_json::Value::as_str)).collect();
        for label in &labels {
            if !found_labels.contains(label) {
                found_labels.push(label);
            }
        }
        for text in query_of(look).into_iter().chain(labels) {
            if !refused.iter().any(|r| r.eq_ignore_ascii_case(text)) {
                refused.push(text.to_string());
            }
        }
    }
    for kind in compared {
        let of_kind = found_labels.iter().filter(|l| crate::reasoning::class_of(l).eq_ignore_ascii_case(kind)).count();
        if of_kind < 2 {
            refused.retain(|r| !r.eq_ignore_ascii_case(kind));
        }
    }
    Some((skill, refused))
}

/// The name of the object the gripper holds, as the call that took it named it: the last call
/// that took something ([`crate::memory::Moved::took`]) with no call naming a held object
/// ([`crate::schema::HELD_ARGUMENT`], a put, even one that failed: it may have dropped it) after
/// it.
fn held(records: &[StepRecord]) -> Option<&str> {
    let mut held = None;
    for record in records.iter().filter(|r| r.executed) {
        if record.outcome.is_success() && record.moved.took.is_some() {
            held = crate::schema::first_object_name(record.arguments());
        } else if record.arguments().get(crate::schema::HELD_ARGUMENT).is_some() {
            held = None;
        }
    }
    held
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
