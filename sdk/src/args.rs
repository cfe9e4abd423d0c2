//! Argument types most skills share, with the JSON Schemas the planner validates against.

use schemars::{JsonSchema, Schema, SchemaGenerator, json_schema};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;

/// Image width in pixels; boxes are bounded by it.
pub const IMAGE_WIDTH: f64 = 640.0;
/// Image height in pixels; boxes are bounded by it.
pub const IMAGE_HEIGHT: f64 = 480.0;

/// A bounding box `[x0, y0, x1, y1]` in image pixels, as a detection returned it.
///
/// Typed as an array of exactly four bounded numbers (the reference code's string form is a
/// dialect the planner's parser converts before validation). Its schema carries
/// `"x-lightplanner-source": "detection"`: the host accepts only a box a detection returned
/// for the object the call names (the string argument `object`, or the one a field's
/// `#[schemars(extend("x-lightplanner-label" = "object2"))]` names), and the step grammar
/// offers only those.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PixelBox(pub [f64; 4]);

impl PixelBox {
    /// The box centre `(u, v)`: where the paper's GetPickPos reads the depth.
    pub fn centre(&self) -> (f64, f64) {
        let [x0, y0, x1, y1] = self.0;
        ((x0 + x1) / 2.0, (y0 + y1) / 2.0)
    }

    /// The four corners, clockwise from the top-left.
    pub fn corners(&self) -> [(f64, f64); 4] {
        let [x0, y0, x1, y1] = self.0;
        [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    }
}

impl JsonSchema for PixelBox {
    fn schema_name() -> Cow<'static, str> {
        "PixelBox".into()
    }

    fn inline_schema() -> bool {
        true
    }

    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        let x = json_schema!({"type": "number", "minimum": 0, "maximum": IMAGE_WIDTH as u64});
        let y = json_schema!({"type": "number", "minimum": 0, "maximum": IMAGE_HEIGHT as u64});
        json_schema!({
            "type": "array",
            "description": "Bounding box [x0, y0, x1, y1] in image pixels, copied from a detection result.",
            "x-lightplanner-source": "detection",
            "prefixItems": [x, y, x, y],
            "items": false,
            "minItems": 4,
            "maxItems": 4
        })
    }
}

/// The name of an object as the task or a detection calls it ("red block", "bowl").
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObjectName(pub String);

impl std::fmt::Display for ObjectName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl JsonSchema for ObjectName {
    fn schema_name() -> Cow<'static, str> {
        "ObjectName".into()
    }

    fn inline_schema() -> bool {
        true
    }

    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({"type": "string", "minLength": 1, "maxLength": 64})
    }
}
