//! The reference check: what JSON Schema cannot say about a call. An argument annotated
//! `"x-lightplanner-source": "detection"` (a `box`) must be a box that a detection of this run
//! returned, for the object the call names. A made-up or misremembered box would move the arm
//! to the wrong place, so it is refused before anything runs, like a schema violation, and the
//! model is told which boxes it may copy. The step grammar (`planner::grammar`) makes the same
//! rule impossible to break; this check holds for every model, constrained or not.

use crate::action::ParsedAction;
use crate::memory::{Candidate, box_text, label_matches};
use crate::outcome::Violation;
use crate::schema::DetectionSource;
use serde_json::Value;

/// What every violation of this check says (how reports tell it from a schema violation).
pub const NOT_DETECTED: &str = "is no detected box";

/// Whether `violation` came from this check.
pub fn is_reference_violation(violation: &Violation) -> bool {
    violation.reason.contains(NOT_DETECTED)
}

/// How far (pixels, per coordinate) a copied box may be from the detected one: copies that
/// round to whole pixels pass.
const TOLERANCE_PX: f64 = 0.5;

/// The violations of `action`'s detection-sourced arguments. A field whose value is not four
/// numbers is left to the schema validator.
pub fn check(action: &ParsedAction, sources: &[DetectionSource], candidates: &[Candidate]) -> Vec<Violation> {
    let mut violations = Vec::new();
    for source in sources {
        let Some(bbox) = action.arguments.get(&source.field).and_then(as_box) else { continue };
        let label = source.label.as_ref().and_then(|l| action.arguments.get(l)).and_then(Value::as_str);
        let allowed = allowed_boxes(label, candidates);
        if allowed.iter().any(|c| same_box(&c.bbox, &bbox)) {
            continue;
        }
        let pointer = format!("/{}", source.field);
        let given = box_text(&bbox);
        let reason = if candidates.is_empty() {
            format!("{given} {NOT_DETECTED}: no detection has returned a box yet; detect the object first")
        } else {
            match label {
                Some(l) if allowed.iter().any(|c| label_matches(l, &c.label)) => {
                    let boxes: Vec<String> = allowed.iter().map(|c| box_text(&c.bbox)).collect();
                    format!("{given} {NOT_DETECTED}; for '{l}' copy {}", boxes.join(" or "))
                }
                _ => {
                    let listed: Vec<String> =
                        allowed.iter().map(|c| format!("{} {}", c.label, box_text(&c.bbox))).collect();
                    format!("{given} {NOT_DETECTED}; the latest detection returned {}", listed.join(", "))
                }
            }
        };
        violations.push(Violation { pointer, reason });
    }
    violations
}

/// The boxes a call naming `label` may use: those detected with a label it matches
/// ([`label_matches`]), else (a name no detection matched, or none given) every box of the
/// latest detection.
pub fn allowed_boxes<'a>(label: Option<&str>, candidates: &'a [Candidate]) -> Vec<&'a Candidate> {
    if let Some(label) = label {
        let matching: Vec<&Candidate> = candidates.iter().filter(|c| label_matches(label, &c.label)).collect();
        if !matching.is_empty() {
            return matching;
        }
    }
    candidates.iter().filter(|c| c.latest).collect()
}

fn as_box(value: &Value) -> Option<[f64; 4]> {
    let items = value.as_array().filter(|a| a.len() == 4)?;
    let mut out = [0.0; 4];
    for (slot, v) in out.iter_mut().zip(items) {
        *slot = v.as_f64()?;
    }
    Some(out)
}

fn same_box(a: &[f64; 4], b: &[f64; 4]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= TOLERANCE_PX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::action::Dialect;
    use serde_json::json;

    fn candidate(label: &str, bbox: [f64; 4], latest: bool) -> Candidate {
        Candidate { label: label.into(), bbox, step: 1, latest }
    }

    fn pick(args: Value) -> ParsedAction {
        ParsedAction { name: "pick".into(), arguments: args, dialect: Dialect::Native, repairs: vec![] }
    }

    fn sources() -> Vec<DetectionSource> {
        vec![DetectionSource { field: "box".into(), label: Some("object".into()) }]
    }

    #[test]
    fn a_detected_box_passes_and_a_made_up_one_is_refused() {
        let seen = [
            candidate("red block", [10.0, 20.0, 30.0, 40.0], true),
            candidate("blue block", [50.0, 20.0, 70.0, 40.0], true),
        ];
        let ok = pick(json!({"object": "red block", "box": [10, 20, 30, 40]}));
        assert!(check(&ok, &sources(), &seen).is_empty());
        let rounded = pick(json!({"object": "Red block", "box": [10.4, 20, 30, 40]}));
        assert!(check(&rounded, &sources(), &seen).is_empty());
        let made_up = pick(json!({"object": "red block", "box": [12, 420, 52, 460]}));
        let v = check(&made_up, &sources(), &seen);
        assert_eq!(v.len(), 1);
        assert_eq!(v[0].pointer, "/box");
        assert!(v[0].reason.contains("[12, 420, 52, 460] is no detected box"), "{}", v[0].reason);
        assert!(v[0].reason.contains("for 'red block' copy [10, 20, 30, 40]"), "{}", v[0].reason);
        assert!(!v[0].reason.contains("blue block"), "only the named object's boxes are offered: {}", v[0].reason);
    }

    #[test]
    fn the_box_of_another_detected_object_is_refused_for_a_named_one() {
        let seen = [
            candidate("red block", [10.0, 20.0, 30.0, 40.0], true),
            candidate("blue block", [50.0, 20.0, 70.0, 40.0], true),
        ];
        let swapped = pick(json!({"object": "red block", "box": [50, 20, 70, 40]}));
        assert_eq!(check(&swapped, &sources(), &seen).len(), 1);
    }

    #[test]
    fn an_unknown_label_may_use_any_box_of_the_latest_detection_only() {
        let seen = [
            candidate("red block", [10.0, 20.0, 30.0, 40.0], true),
            candidate("bowl", [100.0, 100.0, 200.0, 200.0], false),
        ];
        let latest = pick(json!({"object": "block", "box": [10, 20, 30, 40]}));
        assert!(check(&latest, &sources(), &seen).is_empty());
        let older = pick(json!({"object": "block", "box": [100, 100, 200, 200]}));
        assert_eq!(check(&older, &sources(), &seen).len(), 1);
        let named_older = pick(json!({"object": "the bowl", "box": [100, 100, 200, 200]}));
        assert!(check(&named_older, &sources(), &seen).is_empty());
    }

    #[test]
    fn with_no_detection_every_box_is_refused_and_the_reason_says_detect_first() {
        let v = check(&pick(json!({"object": "red block", "box": [10, 20, 30, 40]})), &sources(), &[]);
        assert!(v[0].reason.contains("no detection has returned a box yet"), "{}", v[0].reason);
    }

    #[test]
    fn a_name_matches_the_labels_that_hold_all_its_words() {
        let seen = [
            candidate("drawer", [0.0, 0.0, 100.0, 50.0], true),
            candidate("drawer handle", [20.0, 50.0, 80.0, 60.0], true),
            candidate("red block", [200.0, 200.0, 220.0, 220.0], true),
        ];
        let open = |b: Value| ParsedAction {
            name: "open".into(),
            arguments: json!({"object": "drawer", "box": b}),
            dialect: Dialect::Native,
            repairs: vec![],
        };
        assert!(check(&open(json!([20, 50, 80, 60])), &sources(), &seen).is_empty(), "its handle");
        assert!(check(&open(json!([0, 0, 100, 50])), &sources(), &seen).is_empty());
        assert_eq!(check(&open(json!([200, 200, 220, 220])), &sources(), &seen).len(), 1, "a block is no drawer");
        assert!(check(&pick(json!({"object": "block", "box": [200, 200, 220, 220]})), &sources(), &seen).is_empty());
    }

    #[test]
    fn the_names_a_label_allows_are_the_ones_the_check_accepts() {
        let names = crate::memory::names_for("drawer handle");
        assert_eq!(names, ["drawer handle", "drawer", "handle"]);
        assert!(names.iter().all(|n| label_matches(n, "drawer handle")));
        assert!(!label_matches("drawer knob", "drawer handle"));
        assert!(!label_matches("", "drawer handle"));
    }

    #[test]
    fn a_malformed_box_is_left_to_the_schema() {
        let seen = [candidate("red block", [10.0, 20.0, 30.0, 40.0], true)];
        assert!(check(&pick(json!({"object": "red block", "box": "10, 20"})), &sources(), &seen).is_empty());
    }
}
