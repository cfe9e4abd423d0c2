//! Task templates: each turns a generated scene into a task — an instruction in one of several
//! phrasings, goal predicates the simulator judges, and a reference plan for the oracle. Simple
//! templates name their objects; dynamic ones pick them by a property the planner must read from
//! the detected boxes (largest, smallest, leftmost, rightmost, n-th from a side, nearest to
//! something, on top, hidden in a drawer) or by a condition on what it sees.

use super::scene::{GeneratedScene, Placed, Wants};
use lightplanner_sim::{Category, World};
use rand::RngExt;
use rand::rngs::ChaCha8Rng;
use serde_json::{Value, json};

/// A task a template made, before it is written out.
#[derive(Debug, Clone)]
pub struct Made {
    /// `simple` or `dynamic`.
    pub category: &'static str,
    /// The instruction.
    pub instruction: String,
    /// Goal predicates.
    pub goal: Vec<Value>,
    /// Plan steps.
    pub plan: Vec<Value>,
    /// The template's name (for the bank: what kind of task this is).
    pub template: &'static str,
}

/// A template: what its scene needs, and how it makes a task from one.
#[derive(Debug, Clone, Copy)]
pub struct Template {
    /// Its name.
    pub name: &'static str,
    /// What the scene must hold.
    pub wants: Wants,
    /// Build the task; `None` when this scene does not suit it (no bowl, a tie in size).
    pub make: fn(&GeneratedScene, &World, &mut ChaCha8Rng) -> Option<Made>,
}

fn detect(query: &str) -> Value {
    json!({"skill": "2dDetection", "object": query})
}

fn act(skill: &str, target: &str) -> Value {
    json!({"skill": skill, "target": target})
}

fn put(target: &str, holding: &str) -> Value {
    json!({"skill": "put", "target": target, "holding": holding})
}

fn finish() -> Value {
    json!({"skill": "taskFinish"})
}

fn one<'a, T>(items: &'a [T], rng: &mut ChaCha8Rng) -> &'a T {
    &items[rng.random_range(0..items.len())]
}

/// The seed-0 box of the object named `name` (the first detection with that label).
fn box_of(world: &World, name: &str) -> Option<[f64; 4]> {
    world.detect_ground_truth(name).into_iter().find(|d| d.label == name).map(|d| d.bbox)
}

/// The least difference of two box areas (px²) a task may ask the planner to tell apart ("the
/// largest"): closer than this, a turned block or detection noise could swap them.
pub const AREA_GAP: f64 = 600.0;

fn area(b: [f64; 4]) -> f64 {
    crate::stacked::area(&b)
}

fn centre_u(b: [f64; 4]) -> f64 {
    (b[0] + b[2]) / 2.0
}

/// The visible blocks ordered by `key` of their boxes (ascending); `None` when two are too close
/// to tell apart (a tie a planner could not resolve from the numbers).
fn ordered<'a>(
    scene: &'a GeneratedScene,
    world: &World,
    key: fn([f64; 4]) -> f64,
    gap: f64,
) -> Option<Vec<&'a Placed>> {
    let mut keyed: Vec<(f64, &Placed)> = scene
        .visible_blocks()
        .into_iter()
        .filter(|b| b.on.is_none())
        .map(|b| Some((key(box_of(world, &b.name)?), b)))
        .collect::<Option<_>>()?;
    keyed.sort_by(|a, b| a.0.total_cmp(&b.0));
    if keyed.windows(2).any(|w| w[1].0 - w[0].0 < gap) {
        return None;
    }
    Some(keyed.into_iter().map(|(_, b)| b).collect())
}

/// A destination for a held block: a container (into) or a plate (onto), with its words.
fn destination<'a>(scene: &'a GeneratedScene, rng: &mut ChaCha8Rng) -> Option<(&'a Placed, &'static str)> {
    let options: Vec<&Placed> = scene
        .objects
        .iter()
        .filter(|o| matches!(o.category, Category::Bowl | Category::Box | Category::Plate))
        .collect();
    if options.is_empty() {
        return None;
    }
    let d = *one(&options, rng);
    Some((d, if d.category == Category::Plate { "on" } else { "in" }))
}

fn goal_for(held: &str, d: &Placed, preposition: &str) -> Value {
    if preposition == "in" { json!({"in": [held, d.id]}) } else { json!({"on": [held, d.id]}) }
}

fn pick_simple(scene: &GeneratedScene, _: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let b = *one(&scene.visible_blocks(), rng);
    let instruction =
        one(&["Pick up the {}.", "Grab the {}.", "Lift the {} off the table."], rng).replace("{}", &b.name);
    Some(Made {
        category: "simple",
        instruction,
        goal: vec![json!({"holding": b.id})],
        plan: vec![detect("block"), act("pick", &b.id), finish()],
        template: "pick-named",
    })
}

fn place_named(scene: &GeneratedScene, _: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let blocks = scene.visible_blocks();
    let b = *one(&blocks, rng);
    let (d, prep) = destination(scene, rng)?;
    let phrase = one(&["Put the {b} {p} the {d}.", "Place the {b} {p} the {d}.", "Move the {b} {p} the {d}."], rng);
    let p = if prep == "in" { one(&["in", "into"], rng) } else { "on" };
    Some(Made {
        category: "simple",
        instruction: phrase.replace("{b}", &b.name).replace("{p}", p).replace("{d}", &d.name),
        goal: vec![goal_for(&b.id, d, prep), json!({"holding": null})],
        plan: vec![detect("block"), act("pick", &b.id), detect(&d.name), put(&d.id, &b.id), finish()],
        template: "place-named",
    })
}

fn stack_named(scene: &GeneratedScene, _: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let blocks = scene.visible_blocks();
    if blocks.len() < 2 {
        return None;
    }
    let i = rng.random_range(0..blocks.len());
    let j = (i + 1 + rng.random_range(0..blocks.len() - 1)) % blocks.len();
    let (top, base) = (blocks[i], blocks[j]);
    if top.edge > base.edge {
        return None;
    }
    let phrase = one(&["Put the {a} on the {b}.", "Stack the {a} on top of the {b}."], rng);
    Some(Made {
        category: "simple",
        instruction: phrase.replace("{a}", &top.name).replace("{b}", &base.name),
        goal: vec![json!({"on": [top.id, base.id]}), json!({"holding": null})],
        plan: vec![detect("block"), act("pick", &top.id), put(&base.id, &top.id), finish()],
        template: "stack-named",
    })
}

fn press(scene: &GeneratedScene, _: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let b = scene.first(Category::Button)?;
    let (verb, goal) = if b.pressed { ("Release", "button_released") } else { ("Press", "button_pressed") };
    let then = destination(scene, rng).map(|(d, prep)| (*one(&scene.visible_blocks(), rng), d, prep));
    let mut plan = vec![detect(&b.name), act("pushButton", &b.id)];
    let mut state = serde_json::Map::new();
    state.insert(goal.to_string(), b.id.clone().into());
    let mut goals = vec![Value::Object(state)];
    let mut instruction = format!("{verb} the {}.", b.name);
    if let Some((x, d, prep)) = then.filter(|_| rng.random_bool(0.6)) {
        instruction = format!("{verb} the {}, then put the {} {prep} the {}.", b.name, x.name, d.name);
        plan.extend([detect("block"), act("pick", &x.id), detect(&d.name), put(&d.id, &x.id)]);
        goals.extend([goal_for(&x.id, d, prep), json!({"holding": null})]);
    }
    plan.push(finish());
    Some(Made { category: "simple", instruction, goal: goals, plan, template: "press" })
}

fn wipe(scene: &GeneratedScene, _: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let s = scene.first(Category::Stain)?;
    let mut plan = vec![detect(&s.name), act("wipe", &s.id)];
    let mut goals = vec![json!({"stain_clean": s.id})];
    let mut instruction = one(&["Wipe the {} off the table.", "Clean the {}."], rng).replace("{}", &s.name);
    if let Some((d, prep)) = destination(scene, rng).filter(|_| rng.random_bool(0.6)) {
        let x = *one(&scene.visible_blocks(), rng);
        instruction = format!("Wipe the {}, then put the {} {prep} the {}.", s.name, x.name, d.name);
        plan.extend([detect("block"), act("pick", &x.id), detect(&d.name), put(&d.id, &x.id)]);
        goals.extend([goal_for(&x.id, d, prep), json!({"holding": null})]);
    }
    plan.push(finish());
    Some(Made { category: "simple", instruction, goal: goals, plan, template: "wipe" })
}

fn drawer_put(scene: &GeneratedScene, _: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let drawer = scene.first(Category::Drawer)?;
    let b = *one(&scene.visible_blocks(), rng);
    let close = rng.random_bool(0.5);
    let mut plan =
        vec![detect("drawer"), act("open", &drawer.id), detect("block"), act("pick", &b.id), detect("drawer")];
    plan.push(put(&drawer.id, &b.id));
    let mut goals = vec![json!({"in": [b.id, drawer.id]}), json!({"holding": null})];
    let instruction = if close {
        plan.extend([detect("drawer"), act("close", &drawer.id)]);
        goals.push(json!({"drawer_closed": drawer.id}));
        format!("Open the drawer, put the {} in it and close the drawer.", b.name)
    } else {
        format!("Open the drawer and put the {} in it.", b.name)
    };
    plan.push(finish());
    Some(Made { category: "simple", instruction, goal: goals, plan, template: "drawer-put" })
}

/// Largest or smallest, by box area.
fn by_size(scene: &GeneratedScene, world: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let sorted = ordered(scene, world, area, AREA_GAP)?;
    if sorted.len() < 2 {
        return None;
    }
    let (word, b) = if rng.random_bool(0.5) { ("largest", sorted[sorted.len() - 1]) } else { ("smallest", sorted[0]) };
    size_or_side(scene, rng, word, b, "by-size")
}

/// Leftmost, rightmost or second from a side, by the box centre in the image.
fn by_side(scene: &GeneratedScene, world: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let sorted = ordered(scene, world, centre_u, 25.0)?;
    if sorted.len() < 2 {
        return None;
    }
    let n = sorted.len();
    let mut choices = vec![("leftmost", sorted[0]), ("rightmost", sorted[n - 1])];
    if n >= 3 {
        choices.push(("second block from the left", sorted[1]));
        choices.push(("second block from the right", sorted[n - 2]));
    }
    let (word, b) = *one(&choices, rng);
    size_or_side(scene, rng, word, b, "by-side")
}

fn size_or_side(
    scene: &GeneratedScene,
    rng: &mut ChaCha8Rng,
    word: &str,
    b: &Placed,
    template: &'static str,
) -> Option<Made> {
    let noun = if word.contains("block") { word.to_string() } else { format!("{word} block") };
    match destination(scene, rng).filter(|_| rng.random_bool(0.7)) {
        Some((d, prep)) => Some(Made {
            category: "dynamic",
            instruction: format!("Put the {noun} {prep} the {}.", d.name),
            goal: vec![goal_for(&b.id, d, prep), json!({"holding": null})],
            plan: vec![detect("block"), act("pick", &b.id), detect(&d.name), put(&d.id, &b.id), finish()],
            template,
        }),
        None => Some(Made {
            category: "dynamic",
            instruction: format!("Pick up the {noun}."),
            goal: vec![json!({"holding": b.id})],
            plan: vec![detect("block"), act("pick", &b.id), finish()],
            template,
        }),
    }
}

/// One block picked by one property and stacked on another picked by another ("the smallest
/// block on the largest block", "the leftmost block on the largest").
fn stack_by(scene: &GeneratedScene, world: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let by_area = ordered(scene, world, area, AREA_GAP)?;
    if by_area.len() < 3 {
        return None;
    }
    let largest = by_area[by_area.len() - 1];
    let (word, top) = if rng.random_bool(0.5) {
        ("smallest", by_area[0])
    } else {
        let by_u = ordered(scene, world, centre_u, 25.0)?;
        let (w, b) = *one(&[("leftmost", by_u[0]), ("rightmost", by_u[by_u.len() - 1])], rng);
        (w, b)
    };
    if top.id == largest.id || top.edge > largest.edge {
        return None;
    }
    Some(Made {
        category: "dynamic",
        instruction: format!("Put the {word} block on the largest block."),
        goal: vec![json!({"on": [top.id, largest.id]}), json!({"holding": null})],
        plan: vec![detect("block"), act("pick", &top.id), put(&largest.id, &top.id), finish()],
        template: "stack-by",
    })
}

/// The block nearest to another object, by box centres.
fn nearest(scene: &GeneratedScene, world: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let (d, prep) = destination(scene, rng)?;
    let anchors: Vec<&Placed> =
        scene.objects.iter().filter(|o| o.category != Category::Block && o.id != d.id && o.inside.is_none()).collect();
    if anchors.is_empty() {
        return None;
    }
    let anchor = *one(&anchors, rng);
    let a = box_of(world, &anchor.name)?;
    let centre = |b: [f64; 4]| ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
    let (ax, ay) = centre(a);
    let mut dist: Vec<(f64, &Placed)> = scene
        .visible_blocks()
        .into_iter()
        .filter(|b| b.on.is_none())
        .map(|b| {
            let (x, y) = centre(box_of(world, &b.name)?);
            Some(((x - ax).hypot(y - ay), b))
        })
        .collect::<Option<_>>()?;
    dist.sort_by(|p, q| p.0.total_cmp(&q.0));
    if dist.len() < 2 || dist[1].0 - dist[0].0 < 30.0 {
        return None;
    }
    let b = dist[0].1;
    Some(Made {
        category: "dynamic",
        instruction: format!("Put the block nearest to the {} {prep} the {}.", anchor.name, d.name),
        goal: vec![goal_for(&b.id, d, prep), json!({"holding": null})],
        plan: vec![
            detect("block"),
            detect(&anchor.name),
            act("pick", &b.id),
            detect(&d.name),
            put(&d.id, &b.id),
            finish(),
        ],
        template: "nearest",
    })
}

/// The block sitting on another one.
fn on_top(scene: &GeneratedScene, _: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let top = scene.objects.iter().find(|o| o.on.is_some())?;
    let (d, prep) = destination(scene, rng)?;
    let phrase = one(
        &[
            "Put the block that sits on another block {p} the {d}.",
            "Take the block off the top of the stack and put it {p} the {d}.",
        ],
        rng,
    );
    Some(Made {
        category: "dynamic",
        instruction: phrase.replace("{p}", prep).replace("{d}", &d.name),
        goal: vec![goal_for(&top.id, d, prep), json!({"holding": null})],
        plan: vec![detect("block"), act("pick", &top.id), detect(&d.name), put(&d.id, &top.id), finish()],
        template: "on-top",
    })
}

/// The block hidden in the drawer.
fn hidden(scene: &GeneratedScene, _: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let drawer = scene.first(Category::Drawer)?;
    let b = scene.objects.iter().find(|o| o.inside.as_deref() == Some(drawer.id.as_str()))?;
    let (d, prep) = destination(scene, rng)?;
    let close = rng.random_bool(0.5);
    let mut plan =
        vec![detect("drawer"), act("open", &drawer.id), detect("block"), act("pick", &b.id), detect(&d.name)];
    plan.push(put(&d.id, &b.id));
    let mut goals = vec![goal_for(&b.id, d, prep), json!({"holding": null})];
    let mut instruction = format!("Put the block hidden in the drawer {prep} the {}.", d.name);
    if close {
        plan.extend([detect("drawer"), act("close", &drawer.id)]);
        goals.push(json!({"drawer_closed": drawer.id}));
        instruction = format!("Put the block hidden in the drawer {prep} the {}, then close the drawer.", d.name);
    }
    plan.push(finish());
    Some(Made { category: "dynamic", instruction, goal: goals, plan, template: "hidden" })
}

/// A condition on what the camera sees: if a block of one colour is there, move it, else another.
fn conditional(scene: &GeneratedScene, _: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let blocks = scene.visible_blocks();
    let (d, prep) = destination(scene, rng)?;
    let present = *one(&blocks, rng);
    let absent = ["teal", "maroon", "olive", "navy", "gold", "silver", "lime", "violet", "coral", "beige"]
        .iter()
        .find(|c| !blocks.iter().any(|b| b.name.starts_with(*c)))?;
    let (asked, other, moved) = if rng.random_bool(0.5) {
        (present.name.clone(), blocks.iter().find(|b| b.id != present.id)?.name.clone(), present)
    } else {
        let fallback = *one(&blocks, rng);
        (format!("{absent} block"), fallback.name.clone(), fallback)
    };
    Some(Made {
        category: "dynamic",
        instruction: format!(
            "If there is {} {asked}, put it {prep} the {}; otherwise put the {other} there.",
            article(&asked),
            d.name
        ),
        goal: vec![goal_for(&moved.id, d, prep), json!({"holding": null})],
        plan: vec![detect("block"), act("pick", &moved.id), detect(&d.name), put(&d.id, &moved.id), finish()],
        template: "conditional",
    })
}

/// One block move inside a two-move task: which block, named or by size, and where it goes.
struct Move<'a> {
    block: &'a Placed,
    /// How the instruction names the block ("green block", "largest block").
    called: String,
    /// A container or plate, or the block it is stacked on.
    onto: &'a Placed,
    /// "in", "into", "on" or "onto", as the instruction says it.
    words: &'static str,
}

/// Two blocks moved in one task ("Put the largest block in the bowl, then put the green block
/// on the plate"): the kind of task a model must not finish half-way. Each block is named or
/// picked by size (largest, smallest: by box area, which a move does not change); each goes into
/// a container, onto a plate or (in a task without size words) onto another block. A named
/// block is never one a size word in the same instruction could pick, so the comparison the
/// reasoning writes is never misleading.
fn two_moves(scene: &GeneratedScene, world: &World, rng: &mut ChaCha8Rng) -> Option<Made> {
    let by_area = ordered(scene, world, area, AREA_GAP)?;
    if by_area.len() < 3 {
        return None;
    }
    let (smallest, largest) = (by_area[0], by_area[by_area.len() - 1]);
    // Which size words the task uses: none, one of them, or both (one per move).
    let sized: Vec<(&Placed, &str)> = match rng.random_range(0..4) {
        0 => vec![],
        1 => vec![(largest, "largest block")],
        2 => vec![(smallest, "smallest block")],
        _ => vec![(largest, "largest block"), (smallest, "smallest block")],
    };
    let extremes = [smallest.id.as_str(), largest.id.as_str()];
    // Blocks that may be named: any, unless a size word is in play (then not an extreme).
    let named: Vec<&Placed> =
        by_area.iter().copied().filter(|b| sized.is_empty() || !extremes.contains(&b.id.as_str())).collect();
    // Each moved block, with the size word that picks it (none when it is named).
    let mut picked: Vec<(&Placed, Option<&str>)> = sized.iter().map(|(b, w)| (*b, Some(*w))).collect();
    while picked.len() < 2 {
        let free: Vec<&Placed> = named.iter().copied().filter(|b| picked.iter().all(|(p, _)| p.id != b.id)).collect();
        if free.is_empty() {
            return None;
        }
        picked.push((*one(&free, rng), None));
    }
    if rng.random_bool(0.5) {
        picked.swap(0, 1);
    }
    let places: Vec<&Placed> = scene
        .objects
        .iter()
        .filter(|o| matches!(o.category, Category::Bowl | Category::Box | Category::Plate))
        .collect();
    let mut moves = Vec::new();
    for (block, called) in &picked {
        let called = called.map_or_else(|| block.name.clone(), str::to_string);
        // A stack base: a named block on the table that no move lifts, at least as wide.
        let bases: Vec<&Placed> = named
            .iter()
            .copied()
            .filter(|b| picked.iter().all(|(p, _)| p.id != b.id) && b.edge >= block.edge)
            .filter(|b| moves.iter().all(|m: &Move| m.onto.id != b.id))
            .collect();
        // Not when a size word is in play: the writer would rank the base by it too.
        let stack = sized.is_empty() && !bases.is_empty() && (places.is_empty() || rng.random_bool(0.3));
        let (onto, words) = if stack {
            (*one(&bases, rng), *one(&["on", "onto"], rng))
        } else if places.is_empty() {
            return None;
        } else {
            let d = *one(&places, rng);
            let words =
                if d.category == Category::Plate { *one(&["on", "onto"], rng) } else { *one(&["in", "into"], rng) };
            (d, words)
        };
        moves.push(Move { block, called, onto, words });
    }
    let clause = |m: &Move| format!("the {} {} the {}", m.called, m.words, m.onto.name);
    let (a, b) = (clause(&moves[0]), clause(&moves[1]));
    let phrase = one(&["Put {a}, then put {b}.", "Put {a} and {b}.", "Move {a}, and then {b}."], rng);
    let mut plan = vec![detect("block")];
    let mut detected: Vec<&str> = Vec::new();
    for m in &moves {
        plan.push(act("pick", &m.block.id));
        let is_block = m.onto.category == Category::Block;
        if !is_block && !detected.contains(&m.onto.name.as_str()) {
            plan.push(detect(&m.onto.name));
            detected.push(&m.onto.name);
        }
        plan.push(put(&m.onto.id, &m.block.id));
    }
    plan.push(finish());
    let mut goal: Vec<Value> = moves
        .iter()
        .map(|m| goal_for(&m.block.id, m.onto, if m.words.starts_with("in") { "in" } else { "on" }))
        .collect();
    goal.push(json!({"holding": null}));
    Some(Made {
        category: if sized.is_empty() { "simple" } else { "dynamic" },
        instruction: phrase.replace("{a}", &a).replace("{b}", &b),
        goal,
        plan,
        template: "two-moves",
    })
}

fn article(word: &str) -> &'static str {
    if word.starts_with(['a', 'e', 'i', 'o', 'u']) { "an" } else { "a" }
}

/// The templates of the worked-example bank, with what their scenes need (the bank is built
/// from exactly these, so adding one here changes the committed bank).
pub fn all() -> Vec<Template> {
    let w = |blocks: usize| Wants { blocks, ..Wants::default() };
    vec![
        Template { name: "pick-named", wants: w(3), make: pick_simple },
        Template { name: "place-named", wants: w(3), make: place_named },
        Template { name: "stack-named", wants: w(3), make: stack_named },
        Template { name: "press", wants: Wants { button: true, ..w(2) }, make: press },
        Template { name: "wipe", wants: Wants { stain: true, ..w(2) }, make: wipe },
        Template { name: "drawer-put", wants: Wants { drawer: true, ..w(2) }, make: drawer_put },
        Template { name: "by-size", wants: w(4), make: by_size },
        Template { name: "by-side", wants: w(4), make: by_side },
        Template { name: "nearest", wants: Wants { button: true, ..w(3) }, make: nearest },
        Template { name: "stack-by", wants: w(4), make: stack_by },
        Template { name: "on-top", wants: Wants { stack: true, ..w(4) }, make: on_top },
        Template { name: "hidden", wants: Wants { drawer: true, hidden: true, ..w(2) }, make: hidden },
        Template { name: "conditional", wants: w(3), make: conditional },
    ]
}

/// The templates training data draws from: the bank's, and the compound ones a fine-tuned model
/// needs to see finished whole (two blocks moved in one task).
pub fn training() -> Vec<Template> {
    let mut out = all();
    out.push(Template { name: "two-moves", wants: Wants { blocks: 4, ..Wants::default() }, make: two_moves });
    out
}

/// The rotation `training()` is drawn in, each template repeated by its weight (`name=w`; the
/// others keep weight 1, and weight 0 leaves a template out). An unknown name is refused with
/// the known ones listed.
pub fn weighted(weights: &[(String, u32)]) -> Result<Vec<Template>, String> {
    let templates = training();
    for (name, _) in weights {
        if !templates.iter().any(|t| t.name == name) {
            let known: Vec<&str> = templates.iter().map(|t| t.name).collect();
            return Err(format!("no template named `{name}` (known: {})", known.join(", ")));
        }
    }
    let weight = |t: &Template| weights.iter().rev().find(|(n, _)| n == t.name).map_or(1, |(_, w)| *w);
    let mut rotation = Vec::new();
    // Interleaved, not in blocks: round r holds every template whose weight exceeds r.
    let rounds = templates.iter().map(weight).max().unwrap_or(0);
    for r in 0..rounds {
        rotation.extend(templates.iter().filter(|t| weight(t) > r).copied());
    }
    if rotation.is_empty() {
        return Err("every template has weight 0".into());
    }
    Ok(rotation)
}
