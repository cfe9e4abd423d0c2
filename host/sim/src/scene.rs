//! Scene model and loading.
//!
//! A scene is a JSON document (schema: `schemas/scene.schema.json`):
//!
//! ```json
//! { "name": "blocks-basic", "description": "...", "objects": [
//!   { "id": "red_block", "name": "red block", "category": "block", "color": "red",
//!     "size": [0.05, 0.05, 0.05], "x": 0.30, "y": 0.10, "yaw": 0.0 },
//!   { "id": "bowl", "name": "bowl", "category": "bowl", "color": "white",
//!     "radius": 0.06, "height": 0.05, "x": 0.15, "y": -0.10 } ] }
//! ```
//!
//! Positions are the bottom centre in the robot frame (metres). `z` is optional: objects settle
//! in file order onto whatever is already placed under their centre (the table, a block, a
//! plate, a container's floor), so a support must come before what rests on it. A given `z`
//! must agree with that settled height to 5 mm. `inside` names the container an object starts
//! in (required for a drawer, whose inside is hidden). Shape: `size` [x, y, z] for a cuboid, or
//! `radius` + `height` for an upright cylinder.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::SimError;

/// What kind of thing an object is; decides how physics and perception treat it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Category {
    /// A rigid cube or cuboid: graspable, stackable, a support for others.
    Block,
    /// An open round container: objects dropped over its opening end up inside it.
    Bowl,
    /// An open rectangular container (a tote or cardboard box without lid).
    Box,
    /// A flat support: objects put on it rest on it.
    Plate,
    /// A cabinet with a sliding drawer pulled open toward the robot by its handle.
    Drawer,
    /// A push button that toggles between pressed and released.
    Button,
    /// A flat dirty area on the table, cleaned by wiping.
    Stain,
    /// A person at the table, modelled by their hands held out over it: seen as "person",
    /// identified by face, a support an object can be handed onto, never grasped. Mobile
    /// scenes only ([`crate::mobile`]).
    Person,
}

impl Category {
    /// The word used in scene files and labels.
    pub fn as_str(self) -> &'static str {
        match self {
            Category::Block => "block",
            Category::Bowl => "bowl",
            Category::Box => "box",
            Category::Plate => "plate",
            Category::Drawer => "drawer",
            Category::Button => "button",
            Category::Stain => "stain",
            Category::Person => "person",
        }
    }

    /// Words a detection query may use for this category (singular, lower case).
    pub fn aliases(self) -> &'static [&'static str] {
        match self {
            Category::Block => &["block", "cube"],
            Category::Bowl => &["bowl"],
            Category::Box => &["box", "bin", "tote"],
            Category::Plate => &["plate", "dish"],
            Category::Drawer => &["drawer", "cabinet"],
            Category::Button => &["button"],
            Category::Stain => &["stain", "dirty", "area", "dirt", "spill", "mess"],
            Category::Person => &["person", "people", "human", "man", "woman", "hand"],
        }
    }

    /// Whether the gripper can grasp and lift it.
    pub fn graspable(self) -> bool {
        matches!(self, Category::Block)
    }

    /// Whether it has an inside that holds objects.
    pub fn is_container(self) -> bool {
        matches!(self, Category::Bowl | Category::Box | Category::Drawer)
    }
}

/// One object of a scene file. Unknown fields are rejected so typos surface.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    /// Unique identifier used by goals and state (`red_block`).
    pub id: String,
    /// Human name; it is the detection label and what queries match (`red block`).
    pub name: String,
    /// Kind of object.
    pub category: Category,
    /// Colour: a palette name (red, green, blue, yellow, orange, purple, pink, white, black,
    /// gray, brown, cyan, wood) or `#rrggbb`; used for rendering.
    pub color: String,
    /// Cuboid dimensions [x, y, z] in metres (before yaw). Exclusive with radius/height.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub size: Option<[f64; 3]>,
    /// Cylinder radius in metres. Needs `height`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    /// Cylinder height in metres. Needs `radius`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height: Option<f64>,
    /// Bottom-centre x (forward from the arm base), metres.
    pub x: f64,
    /// Bottom-centre y (to the robot's left), metres.
    pub y: f64,
    /// Bottom height; omitted means "settle onto what is below".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z: Option<f64>,
    /// Rotation about z, radians.
    #[serde(default)]
    pub yaw: f64,
    /// Id of the container (bowl, box, drawer) the object starts inside.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inside: Option<String>,
    /// Drawer only: how far the drawer slides out, metres (default 80% of the tray depth).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub travel: Option<f64>,
    /// Drawer only: whether it starts fully open (default closed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub open: Option<bool>,
    /// Button only: whether it starts pressed (default released).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pressed: Option<bool>,
    /// Stain only: whether it starts clean (default dirty).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clean: Option<bool>,
    /// Mobile scenes: the site whose table the object is on (default: the start site). `x`
    /// and `y` are then in the frame of the base docked at that site.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub site: Option<String>,
    /// Person only: the face id face recognition reports ("alice").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub face_id: Option<String>,
    /// Person only: the site the person walks to when followed (the same spot at its table).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub walks_to: Option<String>,
}

/// A place a mobile base can dock at: a table in a room, at a map position.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteSpec {
    /// The name navigation takes (`kitchen-counter`).
    pub name: String,
    /// The room it is in (`kitchen`).
    pub room: String,
    /// Free text for people and the planner.
    #[serde(default)]
    pub description: String,
    /// Map position of the docked base, metres (at least 3 m from every other site).
    pub x: f64,
    /// Map position of the docked base, metres.
    pub y: f64,
}

/// Closest two sites may be, so the tables of different sites never interact.
pub const MIN_SITE_DISTANCE: f64 = 3.0;

/// A whole scene: a table top and the objects on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Optional JSON Schema reference for editors (`"$schema"`); ignored.
    #[serde(rename = "$schema", default, skip_serializing_if = "Option::is_none")]
    pub schema: Option<String>,
    /// Scene name (the file stem by convention).
    pub name: String,
    /// Free text for people.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// The objects, supports before what rests on them.
    pub objects: Vec<ObjectSpec>,
    /// Mobile scenes: the sites the base can drive to (empty: a fixed arm at one table).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sites: Vec<SiteSpec>,
    /// Mobile scenes: where the base starts (default: the first site).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_site: Option<String>,
}

/// The solid an object occupies.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case")]
pub enum Shape {
    /// A box with sides `sx`, `sy` (before yaw) and height `sz`.
    Cuboid {
        /// Length along the object's local x.
        sx: f64,
        /// Length along the object's local y.
        sy: f64,
        /// Height.
        sz: f64,
    },
    /// An upright cylinder.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Height.
        height: f64,
    },
}

impl Shape {
    /// Height of the shape.
    pub fn height(&self) -> f64 {
        match *self {
            Shape::Cuboid { sz, .. } => sz,
            Shape::Cylinder { height, .. } => height,
        }
    }
}

/// Parses a colour name or `#rrggbb` into RGB.
pub fn parse_color(s: &str) -> Option<[u8; 3]> {
    let s = s.trim().to_ascii_lowercase();
    if let Some(hex) = s.strip_prefix('#') {
        if hex.len() != 6 {
            return None;
        }
        let v = u32::from_str_radix(hex, 16).ok()?;
        return Some([(v >> 16) as u8, (v >> 8) as u8, v as u8]);
    }
    Some(match s.as_str() {
        "red" => [210, 40, 40],
        "green" => [40, 160, 60],
        "blue" => [40, 80, 210],
        "yellow" => [235, 205, 40],
        "orange" => [240, 130, 30],
        "purple" => [130, 60, 170],
        "pink" => [240, 130, 180],
        "white" => [240, 240, 240],
        "black" => [30, 30, 30],
        "gray" | "grey" => [130, 130, 130],
        "brown" => [120, 80, 40],
        "cyan" => [40, 190, 200],
        "wood" => [170, 120, 70],
        _ => return None,
    })
}

impl Scene {
    /// Parses a scene from JSON text and validates it. Errors name the offending field.
    pub fn from_json_str(text: &str) -> Result<Scene, SimError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        let scene: Scene = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            SimError::InvalidScene(format!("scene JSON at `{path}`: {}", e.inner()))
        })?;
        scene.validate()?;
        Ok(scene)
    }

    /// Reads and parses a scene file (JSON).
    pub fn load(path: &Path) -> Result<Scene, SimError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| SimError::InvalidScene(format!("cannot read scene file {}: {e}", path.display())))?;
        Scene::from_json_str(&text).map_err(|e| SimError::InvalidScene(format!("scene file {}: {e}", path.display())))
    }

    /// Checks shape-level rules serde cannot: unique ids, positive finite sizes, fields that
    /// belong to another category, `inside` naming a container defined earlier.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |i: usize, o: &ObjectSpec, msg: String| {
            SimError::InvalidScene(format!("objects[{i}] (id '{}'): {msg}", o.id))
        };
        if self.objects.is_empty() {
            return Err(SimError::InvalidScene("objects: the scene has no objects".into()));
        }
        self.validate_sites()?;
        for (i, o) in self.objects.iter().enumerate() {
            if o.id.trim().is_empty() || o.name.trim().is_empty() {
                return Err(bad(i, o, "`id` and `name` must be non-empty".into()));
            }
            if self.objects[..i].iter().any(|p| p.id == o.id) {
                return Err(bad(i, o, "`id` is used by an earlier object".into()));
            }
            if parse_color(&o.color).is_none() {
                return Err(bad(i, o, format!("`color` '{}' is not a palette name or #rrggbb", o.color)));
            }
            for (field, v) in
                [("x", Some(o.x)), ("y", Some(o.y)), ("z", o.z), ("yaw", Some(o.yaw)), ("travel", o.travel)]
            {
                if let Some(v) = v
                    && !v.is_finite()
                {
                    return Err(bad(i, o, format!("`{field}` is not a finite number")));
                }
            }
            let shape = o.shape().map_err(|m| bad(i, o, m))?;
            let only = |field: &str, present: bool, cat: Category| {
                if present && o.category != cat {
                    Err(bad(i, o, format!("`{field}` applies only to category '{}'", cat.as_str())))
                } else {
                    Ok(())
                }
            };
            only("travel", o.travel.is_some(), Category::Drawer)?;
            only("open", o.open.is_some(), Category::Drawer)?;
            only("pressed", o.pressed.is_some(), Category::Button)?;
            only("clean", o.clean.is_some(), Category::Stain)?;
            only("face_id", o.face_id.is_some(), Category::Person)?;
            only("walks_to", o.walks_to.is_some(), Category::Person)?;
            if o.category == Category::Person && o.face_id.as_deref().is_none_or(|f| f.trim().is_empty()) {
                return Err(bad(i, o, "a person needs a `face_id`".into()));
            }
            for (field, site) in [("site", &o.site), ("walks_to", &o.walks_to)] {
                if let Some(site) = site
                    && !self.sites.iter().any(|s| &s.name == site)
                {
                    return Err(bad(i, o, format!("`{field}` names '{site}', which is not a site of the scene")));
                }
            }
            if let Some(c) = &o.inside
                && let Some(container) = self.objects[..i].iter().find(|p| &p.id == c)
                && container.site != o.site
            {
                return Err(bad(i, o, format!("`inside` names '{c}', which is at another site")));
            }
            match (o.category, shape) {
                (Category::Drawer, Shape::Cuboid { sx, sy, sz }) => {
                    if sx < 0.06 || sy < 0.08 || sz < 0.04 {
                        return Err(bad(i, o, "`size`: a drawer cabinet needs at least [0.06, 0.08, 0.04]".into()));
                    }
                    if let Some(t) = o.travel
                        && (t <= 0.01 || t > sx - 0.02)
                    {
                        return Err(bad(i, o, format!("`travel` must be in (0.01, {:.3}] m", sx - 0.02)));
                    }
                }
                (Category::Drawer, _) => {
                    return Err(bad(i, o, "a drawer must be a cuboid (`size`)".into()));
                }
                (Category::Stain, s) if s.height() > 0.005 => {
                    return Err(bad(i, o, "a stain must be flat (height at most 0.005 m)".into()));
                }
                _ => {}
            }
            if let Some(c) = &o.inside {
                let Some(container) = self.objects[..i].iter().find(|p| &p.id == c) else {
                    return Err(bad(i, o, format!("`inside` names '{c}', which is not an earlier object")));
                };
                if !container.category.is_container() {
                    return Err(bad(i, o, format!("`inside` names '{c}', which is not a bowl, box or drawer")));
                }
            }
        }
        Ok(())
    }
}

impl Scene {
    fn validate_sites(&self) -> Result<(), SimError> {
        let bad = |msg: String| SimError::InvalidScene(msg);
        for (i, s) in self.sites.iter().enumerate() {
            if s.name.trim().is_empty() || s.room.trim().is_empty() {
                return Err(bad(format!("sites[{i}]: `name` and `room` must be non-empty")));
            }
            if !s.x.is_finite() || !s.y.is_finite() {
                return Err(bad(format!("sites[{i}] ('{}'): `x` and `y` must be finite", s.name)));
            }
            for earlier in &self.sites[..i] {
                if earlier.name == s.name {
                    return Err(bad(format!("sites[{i}]: the name '{}' is used by an earlier site", s.name)));
                }
                let d = (earlier.x - s.x).hypot(earlier.y - s.y);
                if d < MIN_SITE_DISTANCE {
                    return Err(bad(format!(
                        "sites[{i}] ('{}'): {d:.2} m from site '{}'; sites must be at least {MIN_SITE_DISTANCE} m apart",
                        s.name, earlier.name
                    )));
                }
            }
        }
        if let Some(start) = &self.start_site
            && !self.sites.iter().any(|s| &s.name == start)
        {
            return Err(bad(format!("start_site: '{start}' is not a site of the scene")));
        }
        Ok(())
    }

    /// Index of the site the base starts at (0 when the scene names none).
    pub fn start_index(&self) -> usize {
        self.start_site.as_ref().and_then(|n| self.sites.iter().position(|s| &s.name == n)).unwrap_or(0)
    }
}

impl ObjectSpec {
    /// The object's solid, from `size` or `radius` + `height`; the error names the field.
    pub fn shape(&self) -> Result<Shape, String> {
        let ok = |v: f64| v.is_finite() && v > 0.0005 && v <= 1.0;
        match (self.size, self.radius, self.height) {
            (Some([sx, sy, sz]), None, None) => {
                if ok(sx) && ok(sy) && ok(sz) {
                    Ok(Shape::Cuboid { sx, sy, sz })
                } else {
                    Err("`size` entries must be in (0.0005, 1.0] m".into())
                }
            }
            (None, Some(radius), Some(height)) => {
                if ok(radius) && ok(height) && radius <= 0.5 {
                    Ok(Shape::Cylinder { radius, height })
                } else {
                    Err("`radius` and `height` must be in (0.0005, 0.5] and (0.0005, 1.0] m".into())
                }
            }
            _ => Err("give either `size` [x, y, z] or both `radius` and `height`".into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_field_is_named() {
        let e = Scene::from_json_str(
            r#"{"name":"s","objects":[{"id":"a","name":"a","category":"block","colour":"red","size":[0.04,0.04,0.04],"x":0.2,"y":0}]}"#,
        )
        .unwrap_err();
        assert!(e.to_string().contains("colour"), "{e}");
    }

    #[test]
    fn misplaced_field_is_named() {
        let e = Scene::from_json_str(
            r#"{"name":"s","objects":[{"id":"a","name":"a","category":"block","color":"red","size":[0.04,0.04,0.04],"x":0.2,"y":0,"pressed":true}]}"#,
        )
        .unwrap_err();
        assert!(e.to_string().contains("`pressed`"), "{e}");
        let e = Scene::from_json_str(
            r#"{"name":"s","objects":[{"id":"a","name":"a","category":"block","color":"red","radius":0.04,"x":0.2,"y":0}]}"#,
        )
        .unwrap_err();
        assert!(e.to_string().contains("`height`"), "{e}");
    }

    #[test]
    fn colors_parse() {
        assert_eq!(parse_color("#ff0080"), Some([255, 0, 128]));
        assert!(parse_color("Red").is_some());
        assert!(parse_color("mauve").is_none());
    }
}
