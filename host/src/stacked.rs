//! Which detected object sits on which, from the boxes alone: seen from the camera above, a
//! block on a block lies over it, so their boxes overlap far more than two objects side by side
//! ever do (the sides a box takes in by perspective touch at most). The one on top is the box
//! lying more within the other (its whole top face is seen; the one below shows only its rim).
//! Memory states the pairs beside the areas and the left-to-right order, and the reasoning
//! writer gives the comparison for "the block that sits on another block": a 1.5B model reading
//! six boxes cannot tell a stack from them, as it cannot rank twelve areas.

/// Least share of one box within the other for the two to be a stack.
const WITHIN: f64 = 0.5;

/// A box's area in px², zero for a box whose corners are swapped (a detector's boxes are
/// untrusted input): the one area that memory's listing, the writer's comparisons, the stack
/// check and the size margin of [`crate::targets`] all use, so they rank boxes alike.
pub fn area(b: &[f64; 4]) -> f64 {
    (b[2] - b[0]).max(0.0) * (b[3] - b[1]).max(0.0)
}

/// The share of `a`'s area that lies within `b`.
fn share_within(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let own = area(a);
    if own <= 0.0 { 0.0 } else { w * h / own }
}

/// Whether at least half of box `a` lies within box `b`: seen from above, an object in a
/// drawer, a bowl or a box (or on a block) lies so.
pub fn lies_within(a: &[f64; 4], b: &[f64; 4]) -> bool {
    share_within(a, b) >= WITHIN
}

/// The kind a label names, its last word ("block" of "red block"): only objects of one kind
/// are said to stack (a block in a bowl lies within the bowl's box too, and is in it, not on).
fn kind(label: &str) -> &str {
    label.split_whitespace().last().unwrap_or("")
}

/// The stacks among `objects` (label and box), as `(top, below)` indices: each pair of one
/// kind where at least half of one box lies within the other, the top the box more within.
pub fn pairs(objects: &[(&str, [f64; 4])]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for i in 0..objects.len() {
        for j in i + 1..objects.len() {
            let ((la, a), (lb, b)) = (&objects[i], &objects[j]);
            if kind(la) != kind(lb) {
                continue;
            }
            let (in_a, in_b) = (share_within(a, b), share_within(b, a));
            if in_a.max(in_b) < WITHIN {
                continue;
            }
            out.push(if in_a >= in_b { (i, j) } else { (j, i) });
        }
    }
    out
}

/// How memory and the parameter line say a stack: "the white block's box lies over the purple
/// block's: the white block sits on the purple block".
pub fn sentence(top: &str, below: &str) -> String {
    format!("the {top}'s box lies over the {below}'s: the {top} sits on the {below}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_box_within_another_of_its_kind_sits_on_it_and_neighbours_do_not_stack() {
        // The stacking-tower scene: the white block on the purple one; the orange block beside.
        let objects = [
            ("orange block", [124.0, 28.0, 253.0, 163.0]),
            ("white block", [448.0, 49.0, 521.0, 124.0]),
            ("purple block", [407.0, 42.0, 535.0, 169.0]),
            ("bowl", [400.0, 40.0, 540.0, 170.0]),
            ("pink block", [250.0, 30.0, 300.0, 80.0]),
        ];
        assert_eq!(pairs(&objects), vec![(1, 2)]);
        // Partly over (three quarters of the top box): still a stack, the top the more within.
        let objects = [("violet block", [382.0, 332.0, 501.0, 457.0]), ("navy block", [406.0, 362.0, 513.0, 475.0])];
        assert_eq!(pairs(&objects), vec![(1, 0)]);
        assert_eq!(
            sentence("navy block", "violet block"),
            "the navy block's box lies over the violet block's: the navy block sits on the violet block"
        );
    }
}
