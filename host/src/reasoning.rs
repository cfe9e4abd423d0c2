//! The reasoning writer: the three lines before an action (the paper's execution feedback,
//! goal and parameter levels), written from what a planner can observe — the instruction, the
//! outcomes so far and the latest detections — and the action being taken. It never reads a
//! reference plan: a worked example (and a fine-tuning sample) must teach reasoning a model can
//! do itself, not quote an answer it will not have.
//!
//! - **Feedback** says what the last outcome was.
//! - **Goal** names the next subgoal in words, after the instruction.
//! - **Parameters** gives the comparison that picks the box when the instruction asks for a
//!   property ("yellow block 18496 > red block 11025, so the largest is the yellow block") or
//!   a stack ("the white block's box lies over the purple block's"), else which detection's
//!   box it is.

use crate::action::ParsedAction;
use crate::memory::{Candidate, StepRecord, box_text, label_matches};
use serde_json::Value;

/// The three lines, without their labels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Lines {
    /// What the last step's result says.
    pub feedback: String,
    /// The next subgoal, in words.
    pub goal: String,
    /// Why these arguments.
    pub parameters: String,
}

impl Lines {
    /// The reply text before the action, in our reasoning format.
    pub fn text(&self) -> String {
        format!("Feedback: {}\nGoal: {}\nParameters: {}", self.feedback, self.goal, self.parameters)
    }
}

/// A property an instruction picks its object by.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Criterion {
    Largest,
    Smallest,
    Leftmost,
    Rightmost,
    SecondLeft,
    SecondRight,
}

/// Whether `word` picks one object among others by comparing them ("smallest", "leftmost"):
/// a word of no detection label, and one the task gives to the object a criterion chooses.
pub fn is_comparison(word: &str) -> bool {
    const WORDS: &[&str] = &[
        "largest",
        "biggest",
        "larger",
        "bigger",
        "smallest",
        "smaller",
        "tiniest",
        "leftmost",
        "rightmost",
        "second",
        "nearest",
        "closest",
        "furthest",
        "farthest",
    ];
    WORDS.contains(&word.to_ascii_lowercase().as_str())
}

impl Criterion {
    /// Every criterion, in the order a grounded grammar offers them.
    const ALL: [Criterion; 6] = [
        Criterion::Largest,
        Criterion::Smallest,
        Criterion::Leftmost,
        Criterion::Rightmost,
        Criterion::SecondLeft,
        Criterion::SecondRight,
    ];

    /// The criteria an instruction names, in the order it names them.
    fn all_in(instruction: &str) -> Vec<Criterion> {
        let text = instruction.to_lowercase();
        let mut found: Vec<(usize, Criterion)> = [
            ("largest", Criterion::Largest),
            ("biggest", Criterion::Largest),
            ("larger", Criterion::Largest),
            ("smallest", Criterion::Smallest),
            ("smaller", Criterion::Smallest),
            ("second block from the left", Criterion::SecondLeft),
            ("second from the left", Criterion::SecondLeft),
            ("second block from the right", Criterion::SecondRight),
            ("second from the right", Criterion::SecondRight),
            ("leftmost", Criterion::Leftmost),
            ("rightmost", Criterion::Rightmost),
        ]
        .iter()
        .filter_map(|(word, c)| text.find(word).map(|at| (at, *c)))
        .collect();
        found.sort_by_key(|(at, _)| *at);
        found.dedup_by_key(|(_, c)| *c);
        found.into_iter().map(|(_, c)| c).collect()
    }

    /// The other words instructions pick by this criterion with ("larger", "biggest").
    fn synonyms(self) -> &'static [&'static str] {
        match self {
            Criterion::Largest => &["larger", "biggest", "bigger"],
            Criterion::Smallest => &["smaller", "tiniest"],
            Criterion::Leftmost | Criterion::Rightmost | Criterion::SecondLeft | Criterion::SecondRight => &[],
        }
    }

    /// How the goal line names the object this criterion picks, of kind `class` ("largest block").
    fn phrase(self, class: &str) -> String {
        match self {
            Criterion::SecondLeft => format!("second {class} from the left"),
            Criterion::SecondRight => format!("second {class} from the right"),
            other => format!("{} {class}", other.word()),
        }
    }

    fn word(self) -> &'static str {
        match self {
            Criterion::Largest => "largest",
            Criterion::Smallest => "smallest",
            Criterion::Leftmost => "leftmost",
            Criterion::Rightmost => "rightmost",
            Criterion::SecondLeft => "second from the left",
            Criterion::SecondRight => "second from the right",
        }
    }

    /// The candidates ordered so the chosen one is first, with the number compared.
    fn rank<'a>(self, candidates: &[&'a Candidate]) -> Vec<(&'a Candidate, f64)> {
        let area = |c: &Candidate| crate::stacked::area(&c.bbox);
        let centre = |c: &Candidate| (c.bbox[0] + c.bbox[2]) / 2.0;
        let mut keyed: Vec<(&Candidate, f64)> = candidates
            .iter()
            .map(|c| (*c, if matches!(self, Criterion::Largest | Criterion::Smallest) { area(c) } else { centre(c) }))
            .collect();
        keyed.sort_by(|a, b| a.1.total_cmp(&b.1));
        match self {
            Criterion::Largest | Criterion::Rightmost => keyed.reverse(),
            Criterion::SecondLeft => {
                let n = keyed.len().min(1);
                keyed.rotate_left(n);
            }
            Criterion::SecondRight => {
                keyed.reverse();
                let n = keyed.len().min(1);
                keyed.rotate_left(n);
            }
            _ => {}
        }
        keyed
    }

    /// Where the chosen object stands in the order memory states ("By area: the yellow block
    /// is the largest, then ..."): "by area the yellow block is the largest (area 18496): box
    /// [...]", with the whole order for the second from a side.
    fn comparison(self, ranked: &[(&Candidate, f64)]) -> String {
        let chosen = ranked[0];
        let by_area = matches!(self, Criterion::Largest | Criterion::Smallest);
        let mut listed: Vec<&(&Candidate, f64)> = ranked.iter().collect();
        listed.sort_by(|a, b| if by_area { b.1.total_cmp(&a.1) } else { a.1.total_cmp(&b.1) });
        let (order, measure) = if by_area { ("by area", "area") } else { ("from left to right", "centre x") };
        let names: Vec<&str> = listed.iter().map(|(c, _)| c.label.as_str()).collect();
        let within = match self {
            Criterion::SecondLeft | Criterion::SecondRight => format!(" ({})", names.join(", ")),
            _ => String::new(),
        };
        format!(
            "{order}{within} the {} is the {} ({measure} {}): box {}.",
            chosen.0.label,
            self.word(),
            chosen.1 as i64,
            box_text(&chosen.0.bbox)
        )
    }
}

/// The kind of object a label names, its last word ("block" of "red block"): comparisons are
/// made among the candidates of one kind, and a task's place is refused while no box of its
/// kind is remembered.
pub fn class_of(label: &str) -> &str {
    label.split_whitespace().last().unwrap_or("object")
}

/// An object a goal line names, by its label ("red block") or by a property of the boxes memory
/// holds ("largest block"), with the parameter line the writer gives for it: under
/// `--constrain grounded` a goal that names it is followed by exactly this line and a call on
/// this candidate's box, so a model that has said which object it acts on cannot then take
/// another's box.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalPick {
    /// How the goal line names the object ("red block", "largest block", "second block from
    /// the left").
    pub phrase: String,
    /// The writer's parameter line for it ("the red block's box is [...].", "by area the yellow
    /// block is the largest (area 18088): box [307, 165, 440, 301].").
    pub parameters: String,
    /// The candidate it names.
    pub chosen: Candidate,
    /// Whether the phrase counts past the end of a row ("second block from the left"): once a
    /// block of the row is taken the count names another, so a place named so is left open
    /// ([`crate::targets`]).
    pub counted: bool,
}

/// Every object a goal line can name among the candidates: each label held by one candidate
/// alone, then each criterion over each kind with at least two candidates (one alone is named,
/// not compared), ranked as the writer ranks them, the top of the kind's one stack, and the one
/// nearest to, and the one lying within, each object of another kind.
pub fn goal_picks(candidates: &[Candidate]) -> Vec<GoalPick> {
    let mut picks: Vec<GoalPick> = candidates
        .iter()
        .filter(|c| candidates.iter().filter(|other| other.label == c.label).count() == 1)
        .map(|c| GoalPick { phrase: c.label.clone(), parameters: named_line(c), chosen: c.clone(), counted: false })
        .collect();
    let mut classes: Vec<&str> = Vec::new();
    for candidate in candidates {
        let class = class_of(&candidate.label);
        if !classes.contains(&class) {
            classes.push(class);
        }
    }
    for class in classes {
        let peers: Vec<&Candidate> = candidates.iter().filter(|c| class_of(&c.label) == class).collect();
        if peers.len() < 2 {
            continue;
        }
        for criterion in Criterion::ALL {
            let ranked = criterion.rank(&peers);
            let parameters = criterion.comparison(&ranked);
            let counted = matches!(criterion, Criterion::SecondLeft | Criterion::SecondRight);
            // And by the instruction's own word ("the larger block"): the 1.5B said "next I pick
            // up the larger block" and took the smaller (`larger-block-in-drawer-press`).
            for word in criterion.synonyms() {
                let phrase = format!("{word} {class}");
                picks.push(GoalPick { phrase, parameters: parameters.clone(), chosen: ranked[0].0.clone(), counted });
            }
            let chosen = ranked[0].0.clone();
            picks.push(GoalPick { phrase: criterion.phrase(class), parameters, chosen, counted });
        }
        if let Some((top, parameters)) = on_top(&peers) {
            picks.push(GoalPick { phrase: on_top_phrase(class), parameters, chosen: top.clone(), counted: false });
        }
        // Nearest to each object of another kind memory holds one box of: told "Put the block
        // nearest to the plate in the box", the 1.5B said "next I pick the block nearest to the
        // plate" and then listed blocks no detection had found (`nearest-plate-in-box-largest-
        // in-bowl`, eval-results/f7df28e+put-places/q15-long-bound).
        let anchors = candidates
            .iter()
            .filter(|a| class_of(&a.label) != class && candidates.iter().filter(|c| c.label == a.label).count() == 1);
        for anchor in anchors {
            if let Some((nearest, parameters)) = nearest_to(anchor, &peers) {
                let phrase = format!("{class} nearest to the {}", anchor.label);
                picks.push(GoalPick { phrase, parameters, chosen: nearest.clone(), counted: false });
            }
            // The one peer lying within it: "the block hidden in the drawer" once the open
            // drawer shows it (the 1.5B took the block beside the drawer instead,
            // `hidden-block-on-red-close-drawer`, eval-results/f7df28e+put-places/q15-long-bound).
            let inside: Vec<&&Candidate> =
                peers.iter().filter(|c| crate::stacked::lies_within(&c.bbox, &anchor.bbox)).collect();
            if let [inside] = inside[..] {
                let parameters = format!(
                    "the {}'s box lies within the {}'s: box {}.",
                    inside.label,
                    anchor.label,
                    box_text(&inside.bbox)
                );
                for how in ["hidden in", "in", "from"] {
                    let phrase = format!("{class} {how} the {}", anchor.label);
                    let chosen = (*inside).clone();
                    picks.push(GoalPick { phrase, parameters: parameters.clone(), chosen, counted: false });
                }
            }
        }
    }
    picks
}

/// What instructions say to pick the object on top of a stack by ("the block that sits on
/// another block", "the block off the top of the stack"); "stack X on top of Y" names a place.
const ON_TOP: &[&str] = &["sits on another", "top of the stack"];

/// How the goal line names the object on top of a stack: "block that sits on another block".
fn on_top_phrase(class: &str) -> String {
    format!("{class} that sits on another {class}")
}

/// The top of the one stack among the peers of the latest detection (the boxes memory's
/// `Stacked:` line speaks of), or among all remembered peers when the latest detection found
/// none of their kind, with its parameter line; `None` without exactly one object on top of
/// another (a tower of three has two). Having looked for the plate after the blocks, the 1.5B
/// was offered any block for "the block that sits on another block" and took the pink one
/// (`unstack-restack-hold-pink` of lightplan-sim-unseen, eval-results/1099b42/q15-unseen-bound).
fn on_top<'a>(peers: &[&'a Candidate]) -> Option<(&'a Candidate, String)> {
    let mut latest: Vec<&Candidate> = peers.iter().copied().filter(|c| c.latest).collect();
    if latest.is_empty() {
        latest = peers.to_vec();
    }
    let objects: Vec<(&str, [f64; 4])> = latest.iter().map(|c| (c.label.as_str(), c.bbox)).collect();
    let pairs = crate::stacked::pairs(&objects);
    let (top, below) = *pairs.first()?;
    if pairs.iter().any(|&(t, _)| t != top) {
        return None;
    }
    let (top, below) = (latest[top], latest[below]);
    Some((top, format!("{}: box {}.", crate::stacked::sentence(&top.label, &below.label), box_text(&top.bbox))))
}

/// The parameter line for an object the instruction names: "the red block's box is [...]".
fn named_line(chosen: &Candidate) -> String {
    format!("the {}'s box is {}.", chosen.label, box_text(&chosen.bbox))
}

/// A regular expression of the goal lines the writer writes before calling `skill` on the
/// object `phrase` names (`goal` below): "<task>; next I pick the largest block." (for `put`
/// the phrase names the place).
pub fn goal_pattern(skill: &str, phrase: &str) -> String {
    format!("[^\\n]*{}{}", regex_escape(NEXT), goal_tail(skill, phrase))
}

/// What the goal line says after [`NEXT`] before calling `skill` on the object `phrase` names,
/// as a regular expression: "pick the largest block." (or "pick up the largest block", with
/// more words after it), "put the red block on or into the bowl." (or "on", "in", "into", "onto", "on top of": the
/// 1.5B says where it puts in its own words).
pub fn goal_tail(skill: &str, phrase: &str) -> String {
    let phrase = regex_escape(phrase);
    match skill {
        "put" => format!("put the [^\\n]+ {PLACING} the {phrase}\\."),
        // "next I pick up the larger block" matched no pick, left the call free, and the 1.5B
        // took the smaller block (`larger-block-in-drawer-press`, eval-results/19f8608).
        "pick" => format!("pick(?: up)? the {phrase}{MORE}"),
        other => format!("{} the {phrase}{MORE}", regex_escape(verb(other))),
    }
}

/// What a goal line may say about the object after naming it, up to its full stop: "pick up
/// the block from the drawer handle." names the "block from the drawer" (the 1.5B wrote that
/// and its free call took the block beside the drawer, `hidden-block-on-red-close-drawer`,
/// eval-results/19f8608).
const MORE: &str = "(?:[ ,][^\\n]*)?\\.";

/// The words before the place a put's goal line names, as a regular expression.
pub const PLACING: &str = "(?:on or into|on top of|onto|into|on|in)";

/// Where the writer's goal line turns from the task to the step: "<task>; next I pick ...".
pub const NEXT: &str = "; next I ";

/// `text` with the characters a regular expression gives meaning to escaped.
pub fn regex_escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        if "\\.+*?()|[]{}^$#&-~/".contains(c) {
            out.push('\\');
        }
        out.push(c);
    }
    out
}

/// "nearest to the blue button (544, 273): orange block 120 < red block 190, so ...", when the
/// instruction asks for the object nearest to another and both are in memory.
fn nearest(
    instruction: &str,
    chosen: &Candidate,
    peers: &[&Candidate],
    candidates: &[Candidate],
) -> Option<(String, String)> {
    let text = instruction.to_lowercase();
    let after = text.split_once("nearest to the").or_else(|| text.split_once("closest to the"))?.1;
    let anchor = candidates
        .iter()
        .filter(|c| c.label != chosen.label)
        .find(|c| after.trim_start().starts_with(&c.label.to_lowercase()))?;
    let (nearest, line) = nearest_to(anchor, peers)?;
    (nearest == chosen).then(|| (line, anchor.label.clone()))
}

/// The peer nearest to `anchor`'s centre, with the writer's parameter line ("distance from the
/// plate's centre (134, 374): green block 90 < red block 120, so the nearest is the green block:
/// box [...]."); `None` with fewer than two peers.
fn nearest_to<'a>(anchor: &Candidate, peers: &[&'a Candidate]) -> Option<(&'a Candidate, String)> {
    let centre = |b: &[f64; 4]| ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
    let (ax, ay) = centre(&anchor.bbox);
    let mut by_distance: Vec<(&Candidate, f64)> = peers
        .iter()
        .map(|c| {
            let (x, y) = centre(&c.bbox);
            (*c, (x - ax).hypot(y - ay))
        })
        .collect();
    if by_distance.len() < 2 {
        return None;
    }
    by_distance.sort_by(|a, b| a.1.total_cmp(&b.1));
    let chosen = by_distance[0].0;
    let listed: Vec<String> = by_distance.iter().map(|(c, d)| format!("{} {}", c.label, *d as i64)).collect();
    let line = format!(
        "distance from the {}'s centre ({}, {}): {}, so the nearest is the {}: box {}.",
        anchor.label,
        ax as i64,
        ay as i64,
        listed.join(" < "),
        chosen.label,
        box_text(&chosen.bbox)
    );
    Some((chosen, line))
}

/// "a black block was detected, so it is the one to move", or "no black block was detected, so
/// I move the blue block instead", for an instruction of the form "If there is a X, ...;
/// otherwise ... the Y".
fn conditional(instruction: &str, chosen: &Candidate, candidates: &[Candidate]) -> Option<String> {
    let text = instruction.to_lowercase();
    let asked = text.strip_prefix("if there is a ")?.trim_start_matches("n ").split(',').next()?.trim().to_string();
    let seen = candidates.iter().any(|c| c.label.to_lowercase() == asked);
    let boxed = box_text(&chosen.bbox);
    Some(if seen && chosen.label.to_lowercase() == asked {
        format!("a {asked} was detected, so it is the one to move: box {boxed}.")
    } else if !seen {
        format!("no {asked} was detected, so I move the {} instead: box {boxed}.", chosen.label)
    } else {
        return None;
    })
}

/// The object names a call's arguments use, the held one first (`put`: object1, object2).
fn named(action: &ParsedAction) -> Vec<String> {
    crate::schema::OBJECT_ARGUMENTS
        .iter()
        .filter_map(|k| action.arguments.get(*k).and_then(Value::as_str).map(str::to_string))
        .collect()
}

/// The feedback line on the last step's outcome: what the worked examples say, and what the
/// bound step grammar forces (the host knows the outcome; the model copied the previous
/// step's line instead).
pub fn feedback(history: &[StepRecord]) -> String {
    let Some(last) = history.last() else { return "nothing has been done yet.".into() };
    let skill = last.skill().unwrap_or("the last step");
    if !last.outcome.is_success() {
        let said = last.outcome.feedback.as_deref().unwrap_or("no reason given");
        let said: String = said.split_whitespace().collect::<Vec<_>>().join(" ").chars().take(140).collect();
        let said = said.trim_end_matches('.');
        return format!("{skill} failed ({said}); I must try another way.");
    }
    match last.outcome.result.as_ref().and_then(Value::as_array) {
        Some(found) if found.is_empty() => "the detection found nothing.".into(),
        Some(found) => {
            let labels: Vec<&str> = found.iter().filter_map(|d| d["label"].as_str()).collect();
            format!("the detection succeeded and found {}: {}.", labels.len(), labels.join(", "))
        }
        None => format!("{skill} succeeded."),
    }
}

/// The goal line; `picked` is how the instruction names the object the parameter line works out
/// ("largest block"): the goal names that, not the answer, which only the comparison gives.
fn goal(instruction: &str, history: &[StepRecord], action: &ParsedAction, picked: Option<&str>) -> String {
    // What is left of the task (`progress`): the bound step grammar forces the same words.
    let task = crate::progress::remaining(instruction, history);
    let mut names = named(action);
    if let (Some(phrase), Some(last)) = (picked, names.last_mut()) {
        *last = phrase.to_string();
    }
    let next = match (action.name.as_str(), names.as_slice()) {
        // Said after "; next I " like every other step, so the choice to finish is made there,
        // with the last outcome ("put succeeded.") just above: as a goal of its own first
        // words ("everything the task asks ... is done") the 1.5B never chose it after a put.
        ("taskFinish", _) => "next I call taskFinish: everything the task asks is done".to_string(),
        ("2dDetection", [query, ..]) => format!("next I detect \"{query}\" to get the boxes I need"),
        ("put", [held, place, ..]) => format!("next I put the {held} on or into the {place}"),
        (skill, [object, ..]) => format!("next I {} the {object}", verb(skill)),
        (skill, []) => format!("next I call {skill}"),
    };
    format!("{task}; {next}.")
}

/// The verb the goal line uses for a call of `skill` ("press" for `pushButton`, "detect" for
/// a detection, the skill's own name otherwise).
pub fn verb(skill: &str) -> &str {
    match skill {
        "pushButton" => "press",
        "2dDetection" => "detect",
        other => other,
    }
}

/// The parameter line, and how the instruction names the object it works out (when a
/// property or a condition picks it).
fn parameters(instruction: &str, action: &ParsedAction, candidates: &[Candidate]) -> (String, Option<String>) {
    if action.name == "2dDetection" {
        let query = action.arguments.get("object").and_then(Value::as_str).unwrap_or("object");
        return (format!("the query is \"{query}\"."), None);
    }
    let Some(bbox) = action.arguments.get("box").and_then(Value::as_array) else {
        return ("no arguments are needed.".into(), None);
    };
    let target = named(action).last().cloned().unwrap_or_default();
    let chosen = candidates.iter().find(|c| {
        let b = &c.bbox;
        bbox.len() == 4 && bbox.iter().zip(b).all(|(v, x)| v.as_f64().is_some_and(|v| (v - x).abs() < 0.5))
    });
    let Some(chosen) = chosen else { return (format!("the {target}'s box from the detection."), None) };
    // The comparison, when the instruction picks this object by a property.
    let class = class_of(&chosen.label).to_string();
    let peers: Vec<&Candidate> = candidates.iter().filter(|c| class_of(&c.label) == class).collect();
    if let Some((line, anchor)) = nearest(instruction, chosen, &peers, candidates) {
        return (line, Some(format!("{class} nearest to the {anchor}")));
    }
    if let Some(line) = conditional(instruction, chosen, candidates) {
        return (line, Some(format!("{class} the condition asks for")));
    }
    if ON_TOP.iter().any(|w| instruction.to_lowercase().contains(w))
        && let Some((top, line)) = on_top(&peers)
        && top == chosen
    {
        return (line, Some(on_top_phrase(&class)));
    }
    for criterion in Criterion::all_in(instruction) {
        if peers.len() < 2 {
            break;
        }
        let ranked = criterion.rank(&peers);
        if ranked[0].0 == chosen {
            return (criterion.comparison(&ranked), Some(criterion.phrase(&class)));
        }
    }
    if !label_matches(&target, &chosen.label) {
        return (format!("the {} is the {target} here: box {}.", chosen.label, box_text(&chosen.bbox)), None);
    }
    (named_line(chosen), None)
}

/// The three lines before `action`, given the instruction, the steps so far and the boxes
/// memory holds (what the planner shows the model).
pub fn write(instruction: &str, history: &[StepRecord], candidates: &[Candidate], action: &ParsedAction) -> Lines {
    let (parameters, picked) = parameters(instruction, action, candidates);
    Lines { feedback: feedback(history), goal: goal(instruction, history, action, picked.as_deref()), parameters }
}
