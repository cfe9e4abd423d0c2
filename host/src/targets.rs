//! Which boxes the next part of an instruction names: the object it picks or moves and the
//! place it puts that object on, among the boxes memory holds. Where the part's words name
//! exactly one box, the step grammar offers a pick or a put on that box alone, so a goal line
//! that slips past the bound forms cannot take another. Told "Put the leftmost block on the
//! rightmost block, ...", the 1.5B wrote "next I put the blue block on the plate (detect again
//! to act on it)." and its free call put the block on the yellow one, not the rightmost
//! (`leftmost-on-rightmost-smallest-on-plate`, eval-results/30b7338/q15-medium-bound); told
//! "Put the white block on the plate, then ...", it picked the white block again after
//! putting it there (`white-to-plate-two-stacks`, eval-results/ad8bbad/q15-long-bound).

use crate::memory::{Candidate, label_key};
use crate::progress::Part;
use crate::reasoning::{GoalPick, class_of, goal_picks};

/// The labels of the boxes a part names, each `None` where its words name no box memory
/// holds, or several.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Targets {
    /// What the part picks or moves ("the leftmost block": the black block).
    pub moved: Option<String>,
    /// Where a put part puts it ("on the rightmost block": the red block).
    pub place: Option<String>,
}

/// How much larger in box area than every other of its kind an object a size word names must
/// be for the box to say which it is: a rotated block's box grows (the 5 cm orange block of
/// `stacking-tower`, turned 0.4 rad, has a box of 16,510 px² beside the 6 cm purple block's
/// 16,256 at seed 1), so a near tie is left to the model and the grammar's other checks.
pub const SIZE_MARGIN: f64 = 1.1;

/// The words that name an object by its size.
const SIZE_WORDS: &[&str] = &["largest", "smallest", "larger", "smaller", "biggest", "bigger", "tiniest"];

/// The words before a put's place ("on the plate", "on top of the red block"), longest first.
const PLACING: &[&str] = &[" on top of the ", " onto the ", " into the ", " on the ", " in the "];

/// The boxes `part` names among `candidates`: an object by its label when one candidate holds
/// it, or by a comparison, a stack, a nearness or a container the candidates settle
/// ([`goal_picks`]). The place leaves out the n-th from a side: with the moved object in the
/// gripper (and so out of the candidates) the order of what is left is not the order the
/// instruction spoke of, while the largest, the leftmost or the one on top stays the same.
///
/// The object is found among the candidates but those `placed` names (what the puts so far
/// put down): a part that picks "the leftmost block" means one of the row, not the block an
/// earlier part put in the bowl at the left. Offered only the red block in the bowl for "pick
/// up the leftmost block", the 1.5B took it (`look-first-then-sort-row` of
/// lightplan-sim-unseen, eval-results/e183977/q15-unseen-bound).
pub fn of_part(part: &Part, candidates: &[Candidate], placed: &[String]) -> Targets {
    if !["put", "pick"].contains(&part.skill) {
        return Targets::default();
    }
    let text = part.text.trim().trim_end_matches(['.', ',']).to_lowercase();
    let settled =
        |among: &[Candidate]| -> Vec<GoalPick> { goal_picks(among).into_iter().filter(|p| clear(p, among)).collect() };
    let alone = |label: &str, among: &[Candidate]| {
        among.iter().filter(|c| label_key(&c.label) == label_key(label)).count() == 1
    };
    // The object: the longest phrase the words after the verb (and "up", and an article) begin
    // with, followed by nothing or the place (not "the block" of "the block furthest to the
    // right", where a box is labelled "block").
    let movable: Vec<Candidate> =
        candidates.iter().filter(|c| !placed.iter().any(|p| label_key(p) == label_key(&c.label))).cloned().collect();
    let object = text.split_once(' ').map_or("", |(_, rest)| rest);
    let object = object.strip_prefix("up ").unwrap_or(object);
    let object = ["the ", "a ", "an "].iter().find_map(|a| object.strip_prefix(a)).unwrap_or(object);
    let moved = settled(&movable)
        .into_iter()
        .filter(|p| {
            let phrase = p.phrase.to_lowercase();
            object
                .strip_prefix(&phrase)
                .is_some_and(|after| after.is_empty() || PLACING.iter().any(|w| after.starts_with(w)))
        })
        .max_by_key(|p| p.phrase.len())
        .map(|p| p.chosen.label)
        .filter(|label| alone(label, &movable));
    // The place: what follows the last placing words, named whole.
    let place = (part.skill == "put")
        .then(|| {
            let (at, words) =
                PLACING.iter().filter_map(|w| text.rfind(w).map(|at| (at, *w))).max_by_key(|(at, _)| *at)?;
            let phrase = &text[at + words.len()..];
            settled(candidates)
                .into_iter()
                .filter(|p| !p.counted)
                .find(|p| p.phrase.to_lowercase() == phrase)
                .map(|p| p.chosen.label)
                .filter(|label| alone(label, candidates))
        })
        .flatten();
    Targets { moved, place }
}

/// Whether the boxes settle `pick`: always, unless it names its object by size and another box
/// of its kind is within [`SIZE_MARGIN`] of its area.
fn clear(pick: &GoalPick, candidates: &[Candidate]) -> bool {
    let sized = pick.phrase.split(' ').next().is_some_and(|w| SIZE_WORDS.contains(&w));
    let area = |c: &Candidate| crate::stacked::area(&c.bbox);
    let chosen = area(&pick.chosen);
    let kind = class_of(&pick.chosen.label);
    !sized
        || candidates.iter().filter(|c| class_of(&c.label) == kind && c.label != pick.chosen.label).all(|c| {
            let other = area(c);
            chosen.max(other) >= SIZE_MARGIN * chosen.min(other)
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seen(label: &str, bbox: [f64; 4]) -> Candidate {
        Candidate { label: label.into(), bbox, step: 1, latest: true }
    }

    fn blocks() -> Vec<Candidate> {
        vec![
            seen("black block", [10.0, 100.0, 60.0, 150.0]),
            seen("red block", [400.0, 100.0, 480.0, 180.0]),
            seen("green block", [200.0, 100.0, 230.0, 130.0]),
            seen("plate", [250.0, 300.0, 350.0, 400.0]),
        ]
    }

    fn first_part(text: &str) -> Part {
        crate::progress::parts(text).unwrap().remove(0)
    }

    fn targets(moved: Option<&str>, place: Option<&str>) -> Targets {
        Targets { moved: moved.map(String::from), place: place.map(String::from) }
    }

    #[test]
    fn a_comparison_names_the_object_and_the_place() {
        let part =
            first_part("Put the leftmost block on the rightmost block, then put the smallest block on the plate.");
        assert_eq!(of_part(&part, &blocks(), &[]), targets(Some("black block"), Some("red block")));
        let part = crate::progress::parts(
            "Put the leftmost block on the rightmost block, then the smallest block on the plate.",
        )
        .unwrap()
        .remove(1);
        assert_eq!(of_part(&part, &blocks(), &[]), targets(Some("green block"), Some("plate")));
    }

    #[test]
    fn labels_name_them_and_other_words_name_nothing() {
        let part = first_part("Pick up the red block.");
        assert_eq!(of_part(&part, &blocks(), &[]), targets(Some("red block"), None));
        let part = first_part("Put the hidden block into the open drawer.");
        assert_eq!(of_part(&part, &blocks(), &[]), Targets::default());
        let part = first_part("Press the red button.");
        assert_eq!(of_part(&part, &blocks(), &[]), Targets::default());
    }

    #[test]
    fn a_place_counted_from_a_side_or_a_label_two_boxes_hold_is_left_open() {
        let part = first_part("Put the red block on the second block from the left.");
        assert_eq!(of_part(&part, &blocks(), &[]), targets(Some("red block"), None));
        let mut twice = blocks();
        twice.push(seen("red block", [500.0, 100.0, 520.0, 120.0]));
        let part = first_part("Put the red block on the plate.");
        assert_eq!(of_part(&part, &twice, &[]), targets(None, Some("plate")));
    }

    #[test]
    fn a_label_the_object_phrase_only_begins_with_names_nothing() {
        let mut plain = blocks();
        plain.push(seen("block", [300.0, 10.0, 340.0, 50.0]));
        let part = first_part("Move the block furthest to the right into the plate.");
        assert_eq!(of_part(&part, &plain, &[]), targets(None, Some("plate")));
        let part = first_part("Move the block onto the plate.");
        assert_eq!(of_part(&part, &plain, &[]), targets(Some("block"), Some("plate")));
    }

    #[test]
    fn the_block_on_top_is_named_after_a_look_at_something_else() {
        let earlier = |label: &str, bbox: [f64; 4]| Candidate { label: label.into(), bbox, step: 1, latest: false };
        let candidates = vec![
            earlier("purple block", [407.0, 42.0, 535.0, 169.0]),
            earlier("white block", [448.0, 49.0, 521.0, 124.0]),
            earlier("pink block", [139.0, 329.0, 225.0, 417.0]),
            Candidate { step: 2, ..seen("plate", [329.0, 227.0, 551.0, 453.0]) },
        ];
        let part = first_part("Move the block that sits on another block onto the plate, then pick up the pink block.");
        assert_eq!(of_part(&part, &candidates, &[]), targets(Some("white block"), Some("plate")));
    }

    #[test]
    fn what_a_put_placed_is_no_object_of_a_later_part() {
        let mut row = blocks();
        // The green block, put in a bowl at the far left, is now the leftmost box.
        row[2].bbox = [0.0, 300.0, 30.0, 330.0];
        let part = first_part("Pick up the leftmost block.");
        assert_eq!(of_part(&part, &row, &[]), targets(Some("green block"), None));
        assert_eq!(of_part(&part, &row, &["Green block".into()]), targets(Some("black block"), None));
        let part = first_part("Put the red block on the green block.");
        assert_eq!(of_part(&part, &row, &["green block".into()]), targets(Some("red block"), Some("green block")));
    }

    #[test]
    fn sizes_within_the_margin_name_nothing() {
        let part = first_part("Put the smallest block on the largest block.");
        assert_eq!(of_part(&part, &blocks(), &[]), targets(Some("green block"), Some("red block")));
        let mut close = blocks();
        close.push(seen("white block", [100.0, 100.0, 178.0, 178.0]));
        assert_eq!(of_part(&part, &close, &[]), targets(Some("green block"), None), "6084 px² is within 10% of 6400");
    }
}
