//! Random tabletop scenes: a few blocks of distinct colours and sizes, and some of a plate, a
//! bowl, a box, a drawer cabinet (maybe with a block hidden in it), a button and a stain,
//! placed apart from each other inside what the camera sees and the arm reaches. Every object
//! is detectable at seed 0, or the scene is drawn again.

use lightplanner_sim::{Category, Scene, World};
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};
use serde_json::{Value, json};

/// Block colours, all distinct within a scene, as (name, rendering): none is a colour of the
/// shipped scenes, so a model shown a worked example cannot take its answer for its own task's
/// (the step grammar only lets it name objects it detected).
const COLOURS: &[(&str, &str)] = &[
    ("teal", "#008080"),
    ("maroon", "#800000"),
    ("olive", "#808000"),
    ("navy", "#000080"),
    ("gold", "#ffd700"),
    ("silver", "#c0c0c0"),
    ("lime", "#32cd32"),
    ("violet", "#ee82ee"),
    ("coral", "#ff7f50"),
    ("beige", "#f5f5dc"),
];
/// Block edges, metres.
const SIZES: &[f64] = &[0.03, 0.035, 0.04, 0.045, 0.05, 0.055, 0.06];
/// What a stain may be called.
const STAINS: &[&str] = &["juice stain", "ink stain", "tea stain", "wine stain"];

/// One object of a generated scene, as the templates need to know it.
#[derive(Debug, Clone)]
pub struct Placed {
    /// Scene id (`red_block`).
    pub id: String,
    /// Name and detection label (`red block`).
    pub name: String,
    /// Kind.
    pub category: Category,
    /// Where it stands (bottom centre, robot frame).
    pub x: f64,
    /// Where it stands.
    pub y: f64,
    /// Footprint radius used to keep objects apart.
    pub radius: f64,
    /// Block edge (blocks only).
    pub edge: f64,
    /// The block it rests on, for a block placed on another.
    pub on: Option<String>,
    /// The drawer it starts inside.
    pub inside: Option<String>,
    /// Button only: starts pressed.
    pub pressed: bool,
}

/// A generated scene: its objects and the file to write.
#[derive(Debug, Clone)]
pub struct GeneratedScene {
    /// The objects.
    pub objects: Vec<Placed>,
    /// The scene file's JSON.
    pub json: Value,
    /// The scene, parsed.
    pub scene: Scene,
}

impl GeneratedScene {
    /// The object with `id`.
    pub fn object(&self, id: &str) -> Option<&Placed> {
        self.objects.iter().find(|o| o.id == id)
    }

    /// The blocks on the table (not inside a drawer).
    pub fn visible_blocks(&self) -> Vec<&Placed> {
        self.objects.iter().filter(|o| o.category == Category::Block && o.inside.is_none()).collect()
    }

    /// The first object of `category`.
    pub fn first(&self, category: Category) -> Option<&Placed> {
        self.objects.iter().find(|o| o.category == category)
    }
}

/// What a scene should hold beside its blocks.
#[derive(Debug, Clone, Copy, Default)]
pub struct Wants {
    /// Blocks on the table.
    pub blocks: usize,
    /// A drawer cabinet.
    pub drawer: bool,
    /// A block hidden in the drawer.
    pub hidden: bool,
    /// A block on top of another.
    pub stack: bool,
    /// A button.
    pub button: bool,
    /// A stain.
    pub stain: bool,
}

fn free(placed: &[Placed], x: f64, y: f64, radius: f64) -> bool {
    placed
        .iter()
        .filter(|p| p.on.is_none() && p.inside.is_none())
        .all(|p| (p.x - x).hypot(p.y - y) > p.radius + radius + 0.02)
}

/// A scene named `name` holding what `wants` asks, drawn from `seed`; `None` when no layout
/// fits after a few hundred tries.
pub fn generate(name: &str, wants: Wants, seed: u64) -> Option<GeneratedScene> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..50 {
        if let Some(scene) = attempt(name, wants, &mut rng) {
            return Some(scene);
        }
    }
    None
}

fn attempt(name: &str, wants: Wants, rng: &mut ChaCha8Rng) -> Option<GeneratedScene> {
    let mut placed: Vec<Placed> = Vec::new();
    let spot = |placed: &[Placed], radius: f64, rng: &mut ChaCha8Rng| -> Option<(f64, f64)> {
        for _ in 0..200 {
            let x = rng.random_range(0.10..=0.33);
            let y = rng.random_range(-0.15..=0.15);
            if free(placed, x, y, radius) {
                return Some(((x * 100.0).round() / 100.0, (y * 100.0).round() / 100.0));
            }
        }
        None
    };
    let item = |id: &str, name: &str, category: Category, (x, y): (f64, f64), radius: f64| Placed {
        id: id.into(),
        name: name.into(),
        category,
        x,
        y,
        radius,
        edge: 0.0,
        on: None,
        inside: None,
        pressed: false,
    };
    if wants.drawer {
        // Far enough out that its tray, pulled 10 cm toward the arm, stays in the workspace.
        let x = (rng.random_range(0.25..=0.30) * 100.0f64).round() / 100.0;
        let y = (rng.random_range(-0.12..=0.12) * 100.0f64).round() / 100.0;
        placed.push(item("drawer", "drawer", Category::Drawer, (x, y), 0.09));
        // The lane the tray slides into stays clear (a stand-in, never written to the scene).
        placed.push(item("lane", "lane", Category::Stain, (x - 0.12, y), 0.07));
    }
    let mut colours: Vec<(&str, &str)> = COLOURS.to_vec();
    let mut block = |placed: &mut Vec<Placed>, rng: &mut ChaCha8Rng| -> Option<usize> {
        let (colour, _) = colours.remove(rng.random_range(0..colours.len()));
        let edge = SIZES[rng.random_range(0..SIZES.len())];
        let at = spot(placed, edge * 0.75, rng)?;
        let mut b = item(&format!("{colour}_block"), &format!("{colour} block"), Category::Block, at, edge * 0.75);
        b.edge = edge;
        placed.push(b);
        Some(placed.len() - 1)
    };
    let mut table_blocks = Vec::new();
    for _ in 0..wants.blocks {
        table_blocks.push(block(&mut placed, rng)?);
    }
    if wants.stack {
        // The smallest block goes on top of the largest one.
        let mut sorted = table_blocks.clone();
        sorted.sort_by(|&a, &b| placed[a].edge.total_cmp(&placed[b].edge));
        let (top, base) = (*sorted.first()?, *sorted.last()?);
        if top == base || placed[top].edge + 0.015 > placed[base].edge {
            return None;
        }
        let (bx, by, base_id) = (placed[base].x, placed[base].y, placed[base].id.clone());
        let t = &mut placed[top];
        (t.x, t.y, t.on) = (bx, by, Some(base_id));
    }
    if wants.hidden {
        let drawer = placed.iter().find(|p| p.category == Category::Drawer)?.clone();
        let i = block(&mut placed, rng)?;
        let b = &mut placed[i];
        b.edge = 0.04;
        (b.x, b.y, b.inside) = (drawer.x - 0.01, drawer.y, Some(drawer.id.clone()));
    }
    for (category, chance) in [(Category::Plate, 0.7), (Category::Bowl, 0.7), (Category::Box, 0.4)] {
        if rng.random_bool(chance) {
            let radius = match category {
                Category::Plate => 0.07,
                Category::Bowl => 0.055,
                _ => 0.07,
            };
            let at = spot(&placed, radius, rng)?;
            let n = category.as_str();
            placed.push(item(n, n, category, at, radius));
        }
    }
    if wants.button {
        let colour = ["teal", "gold", "navy", "coral"][rng.random_range(0..4)];
        let at = spot(&placed, 0.03, rng)?;
        let mut b = item("button", &format!("{colour} button"), Category::Button, at, 0.03);
        b.pressed = rng.random_bool(0.4);
        placed.push(b);
    }
    if wants.stain {
        let at = spot(&placed, 0.05, rng)?;
        placed.push(item("stain", STAINS[rng.random_range(0..STAINS.len())], Category::Stain, at, 0.05));
    }
    placed.retain(|p| p.id != "lane");
    let json = scene_json(name, &placed);
    let scene = Scene::from_json_str(&json.to_string()).ok()?;
    let world = World::new(&scene, 0).ok()?;
    // Every object on the table must be seen at seed 0; a hidden one only once its drawer opens.
    for p in placed.iter().filter(|p| p.inside.is_none()) {
        if !world.detect_ground_truth(&p.name).iter().any(|d| d.label == p.name) {
            return None;
        }
    }
    Some(GeneratedScene { objects: placed, json, scene })
}

fn scene_json(name: &str, placed: &[Placed]) -> Value {
    let objects: Vec<Value> = placed
        .iter()
        .map(|p| {
            let word = p.name.split_whitespace().next().unwrap_or("white");
            let colour = COLOURS.iter().find(|(n, _)| *n == word).map_or("white", |(_, hex)| *hex);
            let mut o = json!({"id": p.id, "name": p.name, "category": p.category.as_str(), "x": p.x, "y": p.y});
            match p.category {
                Category::Block => {
                    o["color"] = colour.into();
                    o["size"] = json!([p.edge, p.edge, p.edge]);
                }
                Category::Plate => {
                    o["color"] = "white".into();
                    o["radius"] = 0.07.into();
                    o["height"] = 0.015.into();
                }
                Category::Bowl => {
                    o["color"] = "cyan".into();
                    o["radius"] = 0.055.into();
                    o["height"] = 0.05.into();
                }
                Category::Box => {
                    o["color"] = "brown".into();
                    o["size"] = json!([0.10, 0.10, 0.05]);
                }
                Category::Drawer => {
                    o["color"] = "wood".into();
                    o["size"] = json!([0.12, 0.14, 0.08]);
                }
                Category::Button => {
                    o["color"] = colour.into();
                    o["radius"] = 0.025.into();
                    o["height"] = 0.025.into();
                    if p.pressed {
                        o["pressed"] = true.into();
                    }
                }
                Category::Stain => {
                    o["color"] = "brown".into();
                    o["size"] = json!([0.08, 0.06, 0.001]);
                }
                Category::Person => {}
            }
            if let Some(inside) = &p.inside {
                o["inside"] = inside.as_str().into();
            }
            if p.on.is_some() {
                let base = placed.iter().find(|b| Some(&b.id) == p.on.as_ref()).map_or(0.0, |b| b.edge);
                o["z"] = base.into();
            }
            o
        })
        .collect();
    // Supports before what rests on them: a stacked block after its base.
    let mut ordered: Vec<Value> = objects.iter().filter(|o| o.get("z").is_none()).cloned().collect();
    ordered.extend(objects.iter().filter(|o| o.get("z").is_some()).cloned());
    json!({"name": name, "description": "Generated by lightplanner generate-tasks.", "objects": ordered})
}
