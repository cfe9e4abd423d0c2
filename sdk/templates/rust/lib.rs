//! @NAME@: count the visible objects matching a name. A lightplanner skill in Rust.
//!
//! The SDK derives the parameters schema from `Args` (doc comments become the descriptions the
//! LLM sees) and exports the skills listed in `export_pack!`; `lightplanner build .` compiles
//! the crate for wasm32-wasip2 into build/@PACK@.wasm. The schema file @NAME@.json must equal
//! what the code derives (`lightplanner check` compares them; `check --bless` rewrites it).

use lightplanner_sdk::{ObjectName, Outcome, Skill, json, perception};

lightplanner_sdk::skill_args! {
    /// Arguments of `@NAME@`.
    pub struct Args {
        /// What to count, e.g. "block" or "red block".
        object: ObjectName,
    }
}

/// `@NAME@`.
pub struct Count;

impl Skill for Count {
    const NAME: &'static str = "@NAME@";
    const DESCRIPTION: &'static str = "Count the visible objects matching a name. Returns how many were found \
        and their bounding boxes [x0, y0, x1, y1] in pixels.";
    type Args = Args;

    fn run(args: Args) -> Outcome {
        match perception::detect(&args.object.0) {
            Ok(found) if found.is_empty() => Outcome::failed(format!("no {} is visible", args.object)),
            Ok(found) => {
                let boxes: Vec<[i64; 4]> = found
                    .iter()
                    .map(|d| [d.bbox.x0, d.bbox.y0, d.bbox.x1, d.bbox.y1].map(|v| v.round() as i64))
                    .collect();
                Outcome::success_with(json!({ "count": found.len(), "boxes": boxes }))
                    .with_feedback(format!("{} {} found", found.len(), args.object))
            }
            Err(err) => Outcome::failed(format!("detection failed: {err:?}")),
        }
    }
}

lightplanner_sdk::export_pack!(Count);
