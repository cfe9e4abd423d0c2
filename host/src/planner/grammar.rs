//! The grammar of one planning step, generated from the tools the model sees and what memory
//! holds, as an llguidance Lark grammar with embedded JSON Schemas. The local decoder masks
//! every token against it (`llm::constrain`), so a reply cannot be malformed, name an unknown
//! skill, break its skill's schema or use a box no detection returned:
//!
//! ```text
//! Feedback: <one line>          (full: the paper's three levels, each bounded in tokens)
//! Goal: <one line>
//! Parameters: <one line>
//! [action]{"name": "pick", "arguments": {"object": "red block", "box": [10, 20, 30, 40]}}[/action]
//! ```
//!
//! Only feasible calls are offered: a skill whose preconditions do not hold now is left out, and
//! a box only where its object is of a kind the skill acts on (the robot's feasibility check).
//! A skill with a detection-sourced argument (`"x-lightplanner-source": "detection"`) is offered
//! as one alternative per remembered box, its label argument one of the names that box's label
//! allows (`drawer handle`, `drawer`, `handle`: what the reference check accepts); with no
//! box remembered it is not offered at all (the model must detect first). `action` leaves the
//! text before `[action]` free; the reference dialect (`lightplanner-1.5b`) reasons inside
//! `<think>...</think>` instead of our headers.

use crate::memory::{Candidate, names_for};
use crate::reasoning::{GoalPick, NEXT, PLACING, class_of, goal_pattern, goal_picks, goal_tail, regex_escape, verb};
use crate::schema::{DetectionSource, HELD_ARGUMENT};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

/// How much of each reply the decoder constrains (`--constrain`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Constrain {
    /// Nothing: the model writes what it likes; the parser and validator catch mistakes.
    Off,
    /// Only the action: free text up to `[action]`, then a call valid for its skill.
    Action,
    /// The reasoning headers too, each level one bounded line.
    Full,
    /// As `full`, and the parameter line starts with the latest detection's boxes (with centre
    /// and area) written by the host as forced text: the model only compares and chooses.
    Facts,
    /// As `full`, and a goal line that names the next object, by its label or by a property of
    /// the boxes memory holds ("...; next I pick the largest block."), is followed by the
    /// host's parameter line for it (the comparison of those boxes) and a call on its box: the
    /// model says which object (words it can copy from the instruction), the host does the
    /// lookup and arithmetic a 135M model gets wrong half the time.
    Grounded,
    /// As `grounded`, and a goal line that says what it does next ("...; next I open the
    /// drawer.") binds the call to that skill; a step the robot cannot take now (no drawer
    /// detected, the gripper full for a pick) cannot be announced. The 1.5B wrote "next I open
    /// the drawer" and then picked a block, or "next I pick the largest block" with only the
    /// bowl detected and then detected the bowl again. The feedback line is the host's
    /// statement of the last outcome (the writer's, as in the worked examples): after a pick
    /// the 1.5B copied the previous "the detection succeeded and found 4" and put on a block.
    /// So is the goal line's task, up to "; next I ": what is left of it
    /// ([`crate::progress::remaining`]; the 1.5B did the first part of two-part tasks over and
    /// over). The default: the stock 1.5B's short tasks at SR 60 against 44-50 under `full`
    /// (docs/results.md, "Since 2026-12-23"), SR 80 / CR 100 with the forced feedback line
    /// and the examples' first steps ("Since 2026-12-23 (evening)").
    #[default]
    Bound,
}

/// How the model was taught to write a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Style {
    /// Our prompt: the three labelled levels (or none: the `reasoning` ablation), then the action.
    Native {
        /// Whether the reasoning levels come first.
        reasoning: bool,
    },
    /// The released LightPlanner-1.5B's: `<think>...</think>` then the action.
    Reference,
}

/// How long each free part of a reply may be, in tokens: bounded, so a reply always reaches
/// its action within the reply budget (384 tokens by default).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bounds {
    /// The feedback and goal lines (each is one short sentence in the example).
    pub line: usize,
    /// The parameter line (it may compare several boxes).
    pub parameters: usize,
    /// Free reasoning (`action`, the reference dialect's `<think>`).
    pub free: usize,
}

impl Default for Bounds {
    fn default() -> Self {
        Self { line: 48, parameters: 96, free: 320 }
    }
}

/// The JSON layout the model sees in the example: `{"a": 1, "b": [1, 2]}` (llguidance's
/// `x-guidance` options; `serve-llm` writes calls and JSON answers in it too).
pub fn json_layout() -> Value {
    json!({"whitespace_flexible": false, "item_separator": ", ", "key_separator": ": "})
}

/// Everything a step's grammar depends on.
pub struct StepInputs<'a> {
    /// The tools the model sees (OpenAI tools format).
    pub tools: &'a [Value],
    /// The detection-sourced arguments of each skill.
    pub sources: &'a dyn Fn(&str) -> Vec<DetectionSource>,
    /// The boxes memory holds.
    pub candidates: &'a [Candidate],
    /// Token bounds of the free parts.
    pub bounds: Bounds,
    /// The host's statement of the candidates, forced at the start of the parameter line
    /// ([`Constrain::Facts`]); `None` or empty: nothing forced there.
    pub facts: Option<String>,
    /// Whether a call of the skill may run now on the object with the label (`None`: no box):
    /// the robot's feasibility check. Calls it refuses are not offered.
    pub feasible: &'a dyn Fn(&str, Option<&str>) -> bool,
    /// What the gripper holds, by the name the call that took it gave (`None`: nothing or
    /// unknown): the argument naming the held object ([`HELD_ARGUMENT`]) is fixed to it, so a
    /// call cannot say it puts the green block while the gripper holds the blue one.
    pub held: Option<&'a str>,
    /// The host's feedback line on the last outcome (the reasoning writer's, as the worked
    /// examples have it), forced under [`Constrain::Bound`]; `None`: the model writes its own.
    pub feedback: Option<&'a str>,
    /// What the detection skill may be asked now ([`Queries`]); `None`: queries as the skill's
    /// schema allows.
    pub looked: Option<Queries<'a>>,
    /// What is left of the task, as the goal line names it before [`NEXT`]
    /// ([`crate::progress::remaining`]), forced under [`Constrain::Bound`] with the feedback
    /// line; `None`: the model writes its own goal.
    pub task: Option<&'a str>,
}

/// What a detection may be asked now.
#[derive(Debug, Clone, Copy)]
pub struct Queries<'a> {
    /// The detection skill.
    pub skill: &'a str,
    /// The queries it may not be asked (`crate::queries::refused_queries`): no query is one
    /// of them, starts with one or is one's first words ([`crate::queries::is_refused`]), in
    /// the call and in the goal line, so a model that looked in vain can look for something
    /// else instead of being pushed to act.
    pub refused: &'a [String],
    /// The queries it may be asked, refused ones left out (`crate::queries::query_words`: the
    /// names the instruction and the detections so far give); `None`: any name
    /// ([`NAME_CHARS`]). None left: the skill is not offered.
    pub allowed: Option<&'a [String]>,
}

/// The Lark grammar of the next reply; `None` with [`Constrain::Off`].
pub fn build(constrain: Constrain, style: Style, inputs: &StepInputs<'_>) -> Option<String> {
    let call = format!("call: %json {}", calls_schema(inputs));
    let Bounds { line, parameters, free } = inputs.bounds;
    let facts = match (&inputs.facts, constrain) {
        (Some(text), Constrain::Facts) if !text.is_empty() => format!("{} ", Value::from(text.as_str())),
        _ => String::new(),
    };
    let start = match (constrain, style) {
        (Constrain::Off, _) => return None,
        (Constrain::Grounded, Style::Native { reasoning: true }) => grounded(inputs),
        (Constrain::Bound, Style::Native { reasoning: true }) => bound(inputs),
        (
            Constrain::Full | Constrain::Facts | Constrain::Grounded | Constrain::Bound,
            Style::Native { reasoning: false },
        ) => "start: \"[action]\" call \"[/action]\"".to_string(),
        (Constrain::Full | Constrain::Facts, Style::Native { reasoning: true }) => format!(
            "start: \"Feedback: \" feedback \"\\nGoal: \" goal \"\\nParameters: \" {facts}parameters \"\\n[action]\" call \"[/action]\"\n\
             feedback[max_tokens={line}]: /[^\\n]+/\n\
             goal[max_tokens={line}]: /[^\\n]+/\n\
             parameters[max_tokens={parameters}]: /[^\\n]+/"
        ),
        (Constrain::Full | Constrain::Facts | Constrain::Grounded | Constrain::Bound, Style::Reference) => format!(
            "start: \"<think>\" think call \"[/action]\"\n\
             think[lazy, max_tokens={free}]: /(.|\\n)*<\\/think>[ \\n]*\\[action\\]/"
        ),
        (Constrain::Action, _) => format!(
            "start: before call \"[/action]\"\n\
             before[lazy, max_tokens={free}]: /(.|\\n)*\\[action\\]/"
        ),
    };
    Some(format!("{start}\n{call}\n"))
}

/// The grounded step ([`Constrain::Grounded`]): the goal line is either free (any line no pick
/// below matches) with the `full` step after it, or one of the goal lines the writer gives
/// before a call on an object it names or picks by a property, and then the writer's parameter
/// line and that call are the only continuation.
fn grounded(inputs: &StepInputs<'_>) -> String {
    let Bounds { line, parameters, .. } = inputs.bounds;
    let mut rules = vec![
        "start: \"Feedback: \" feedback \"\\nGoal: \" step".to_string(),
        format!("feedback[max_tokens={line}]: /[^\\n]+/"),
        format!("parameters[max_tokens={parameters}]: /[^\\n]+/"),
    ];
    let mut steps = vec!["goal \"\\nParameters: \" parameters \"\\n[action]\" call \"[/action]\"".to_string()];
    let mut patterns = Vec::new();
    for (index, (pattern, pick, tool)) in grounded_picks(inputs).into_iter().enumerate() {
        let forced = Value::from(format!("\nParameters: {}\n[action]", pick.parameters));
        let only = StepInputs {
            tools: std::slice::from_ref(tool),
            candidates: std::slice::from_ref(&pick.chosen),
            facts: None,
            ..*inputs
        };
        steps.push(format!("pick{index} {forced} call{index} \"[/action]\""));
        rules.push(format!("pick{index}[max_tokens={line}]: PICK{index}"));
        rules.push(format!("PICK{index}: /{pattern}/"));
        rules.push(format!("call{index}: %json {}", calls_schema(&only)));
        patterns.push(format!("(?:{pattern})"));
    }
    let free =
        if patterns.is_empty() { "/[^\\n]+/".to_string() } else { format!("/[^\\n]+/ & ~/{}/", patterns.join("|")) };
    rules.push(format!("step: {}", steps.join("\n    | ")));
    rules.push(format!("goal[max_tokens={line}]: GOAL"));
    rules.push(format!("GOAL: {free}"));
    rules.join("\n")
}

/// The bound step ([`Constrain::Bound`]). The goal line is either one without the writer's
/// "; next I " (then the `full` step), or it runs to the first "; next I " and goes on with
/// the words of one feasible skill ("pick", "detect", "call taskFinish"): then the call is of
/// that skill, and a goal that names an object of memory by its label or a property
/// gets the writer's parameter line and that object's box, as under `grounded`. What follows
/// "; next I " is always a feasible skill's words ("need to think" is not offered), and a put's
/// names the held object ("put the red block ..."); the words of a skill the robot cannot call
/// now are not offered. The feedback line is forced when the host gives one
/// ([`StepInputs::feedback`]).
fn bound(inputs: &StepInputs<'_>) -> String {
    let Bounds { line, parameters, .. } = inputs.bounds;
    let next = regex_escape(NEXT);
    let mut rules = match (inputs.feedback, inputs.task) {
        // The host says both what happened and what is left: the model goes on after "; next I ".
        (Some(text), Some(task)) => {
            vec![format!("start: {} then", Value::from(format!("Feedback: {text}\nGoal: {task}{NEXT}")))]
        }
        (Some(text), None) => vec![format!("start: {} step", Value::from(format!("Feedback: {text}\nGoal: ")))],
        (None, _) => vec![
            "start: \"Feedback: \" feedback \"\\nGoal: \" step".to_string(),
            format!("feedback[max_tokens={line}]: /[^\\n]+/"),
        ],
    };
    let forced_task = inputs.feedback.is_some() && inputs.task.is_some();
    rules.push(format!("parameters[max_tokens={parameters}]: /[^\\n]+/"));
    if !forced_task {
        rules.extend([
            format!("task[lazy, max_tokens={line}]: /[^\\n]*{next}/"),
            format!("plain[max_tokens={line}]: PLAIN"),
            format!("PLAIN: /[^\\n]+/ & ~/[^\\n]*{next}[^\\n]*/ & ~/{RUN_ON}/"),
        ]);
    }
    let free = "\"\\nParameters: \" parameters \"\\n[action]\"";
    let steps = [format!("plain {free} call \"[/action]\""), "task then".to_string()];
    let mut thens = Vec::new();
    let mut leads = Vec::new();
    let picks = grounded_picks(inputs);
    for (index, tool) in inputs.tools.iter().enumerate() {
        let function = tool.get("function").unwrap_or(tool);
        let Some(name) = function.get("name").and_then(Value::as_str) else { continue };
        let lead = goal_lead(name, function);
        leads.push(lead.clone());
        let only = StepInputs { tools: std::slice::from_ref(tool), facts: None, ..*inputs };
        if call_branches(&only).is_empty() {
            continue;
        }
        // A put names the object the gripper holds first: holding the pink block, the 1.5B
        // said "next I put the black block on the orange block" and put the pink one there
        // (eval-results/24dfdcc+queries).
        let opening = match inputs.held.filter(|_| puts(name, function, inputs)) {
            Some(held) => format!("{lead} the {}(?:[ ,.;:][^\\n]*)?", held.chars().map(any_case).collect::<String>()),
            None => format!("{lead}{AFTER_WORDS}"),
        };
        let mut tails = Vec::new();
        let moved = if puts(name, function, inputs) { inputs.task.map(moved_only).unwrap_or_default() } else { vec![] };
        let tool_picks = picks.iter().enumerate().filter(|(_, (.., t))| std::ptr::eq(*t, tool));
        for (at, (_, pick, _)) in tool_picks.filter(|(_, (_, pick, _))| !moved.contains(&pick.phrase)) {
            let tail = goal_tail(name, &pick.phrase);
            let forced = Value::from(format!("\nParameters: {}\n[action]", pick.parameters));
            let chosen = StepInputs { candidates: std::slice::from_ref(&pick.chosen), facts: None, ..only };
            // Not a longer phrase that starts with this one: "the block nearest to the drawer
            // handle" is not the block nearest to the drawer with a word more.
            let longer: Vec<String> = picks
                .iter()
                .map(|(_, other, _)| other.phrase.as_str())
                .filter(|other| other.strip_prefix(pick.phrase.as_str()).is_some_and(|rest| rest.starts_with(' ')))
                .map(|other| format!("(?:{})", goal_tail(name, other)))
                .collect();
            let named = match longer.is_empty() {
                true => format!("/{tail}/"),
                false => format!("/{tail}/ & ~/{}/", longer.join("|")),
            };
            thens.push(format!("named{at} {forced} on{at} \"[/action]\""));
            rules.push(format!("named{at}[max_tokens={line}]: NAMED{at}"));
            rules.push(format!("NAMED{at}: {named} & /{opening}/ & ~/{RUN_ON}/"));
            rules.push(format!("on{at}: %json {}", calls_schema(&chosen)));
            tails.push(format!("(?:{tail})"));
        }
        // A quoted query is one the skill may be asked now, and the call asks it, after the
        // writer's parameter line: the 1.5B announced "larger block", "coffee streak" and
        // "pink, orange" (no such names) and its calls then asked for the button, the stain
        // and the plate, seven such steps on one task (`wipe-press-green-on-blue`,
        // eval-results/19f8608/q15-long-bound).
        if let Some(looked) = inputs.looked.filter(|q| q.skill == name)
            && let Some(allowed) = looked.allowed
        {
            let offered = allowed.iter().filter(|q| !crate::queries::is_refused(q, looked.refused));
            for (at, query) in offered.enumerate() {
                let asked = Queries { allowed: Some(std::slice::from_ref(query)), ..looked };
                let asking = StepInputs { looked: Some(asked), facts: None, ..only };
                let forced = Value::from(format!("\nParameters: the query is \"{query}\".\n[action]"));
                // As offered, but for the first letter's case ("blocK" and "bOx" were written
                // under any case).
                let mut letters = query.chars();
                let first = letters.next().map(any_case).unwrap_or_default();
                let quoted = format!("{first}{}", regex_escape(letters.as_str()));
                thens.push(format!("asked{index}x{at} {forced} ask{index}x{at} \"[/action]\""));
                rules.push(format!("asked{index}x{at}[max_tokens={line}]: ASKED{index}X{at}"));
                rules.push(format!("ASKED{index}X{at}: /{lead} \"{quoted}\"[^\\n]*/ & ~/{RUN_ON}/"));
                rules.push(format!("ask{index}x{at}: %json {}", calls_schema(&asking)));
            }
            tails.push(format!("(?:{lead} \"[^\\n]*)"));
        }
        // A refused query is not announced either.
        for looked in inputs.looked.iter().filter(|q| q.skill == name) {
            tails.extend(looked.refused.iter().map(|query| format!("(?:{})", announces(query))));
        }
        // A put names no place of the task memory holds no box of: holding the pink block with
        // only blocks detected, the 1.5B said "put the pink block on the plate" and put it on
        // the orange block, never having looked for the plate (eval-results/73ec4d3).
        if puts(name, function, inputs) {
            let mut places = refused_places(inputs);
            for kind in unfit_places(name, inputs) {
                if !places.contains(&kind) {
                    places.push(kind);
                }
            }
            for place in places {
                let place = regex_escape(&place);
                // Whatever follows the place: told "put the blue block on the plate." was
                // refused, the 1.5B wrote "on the plate (detect again to act on it)." and its
                // free call put the block on the wrong one (h4 medium run,
                // `leftmost-on-rightmost-smallest-on-plate`).
                tails
                    .push(format!("(?:{lead} the [^\\n]+ {PLACING} the (?:[^\\n]* )?{place}(?:[^A-Za-z\\n][^\\n]*)?)"));
            }
            // Nor a place by the words the task gives the object it moves: holding the smallest
            // block of "Put the smallest block on the largest block", the 1.5B said "put the red
            // block on or into the smallest block" and put it on the smallest one left
            // (eval-results/f7df28e, `smallest-on-largest-leftmost-in-bowl`).
            for phrase in &moved {
                let phrase: String = phrase.chars().map(any_case).collect();
                tails.push(format!("(?:{lead} the [^\\n]+ {PLACING} the {phrase}[^\\n]*)"));
            }
        }
        let said =
            if tails.is_empty() { format!("/{opening}/") } else { format!("/{opening}/ & ~/{}/", tails.join("|")) };
        thens.push(format!("said{index} {free} skill{index} \"[/action]\""));
        rules.push(format!("said{index}[max_tokens={line}]: SAID{index}"));
        rules.push(format!("SAID{index}: {said} & ~/{RUN_ON}/"));
        rules.push(format!("skill{index}: %json {}", calls_schema(&only)));
    }
    // What follows "; next I " is the words of a skill feasible now: a goal in other words
    // ("try to detect", "must detect") left the call free, and the 1.5B then put a block or
    // finished where its goal line had said it would look, five times out of five
    // (eval-results/24dfdcc). Only with no such skill is the call left free.
    if thens.is_empty() {
        let leads: Vec<String> = leads.iter().map(|l| format!("(?:{l})")).collect();
        thens.push(format!("other {free} call \"[/action]\""));
        rules.push(format!("other[max_tokens={line}]: OTHER"));
        rules.push(format!("OTHER: /[^\\n]+/ & ~/(?:{}){AFTER_WORDS}/ & ~/{RUN_ON}/", leads.join("|")));
    }
    if !forced_task {
        rules.push(format!("step: {}", steps.join("\n    | ")));
    }
    rules.push(format!("then: {}", thens.join("\n    | ")));
    rules.join("\n")
}

/// Whether the skill puts the held object on a detected place: it names the held object
/// ([`HELD_ARGUMENT`]) and takes a detected box.
fn puts(name: &str, function: &Value, inputs: &StepInputs<'_>) -> bool {
    crate::schema::takes_held(function) && !(inputs.sources)(name).is_empty()
}

/// The phrases the task's words name a moved object by and no place by, where they say which
/// object by a comparison: "smallest block" of "Put the smallest block on the largest block".
/// None where a place is "it" or "there" ("put the largest block on it" may name the smallest
/// block the task put before).
fn moved_only(task: &str) -> Vec<String> {
    let words: Vec<String> = task.split_whitespace().map(str::to_ascii_lowercase).collect();
    let bare = |word: &String| word.trim_end_matches(|c: char| !c.is_alphanumeric()).to_string();
    // The phrase after "the" at `from`, up to a punctuation mark or a word that starts a new
    // clause or a place.
    let phrase_at = |from: usize| {
        let mut phrase = Vec::new();
        for word in words.iter().skip(from).take(4) {
            let word_bare = bare(word);
            if crate::progress::STOPS.contains(&word_bare.as_str()) || word_bare.is_empty() {
                break;
            }
            phrase.push(word_bare.clone());
            if word_bare.len() != word.len() {
                break;
            }
        }
        phrase.join(" ")
    };
    let (mut moved, mut places) = (Vec::new(), Vec::new());
    for (i, word) in words.iter().enumerate() {
        let the_next = words.get(i + 1).map(String::as_str) == Some("the");
        if crate::progress::completing_skill(word) == Some("put") && the_next {
            moved.push(phrase_at(i + 2));
        } else if ["on", "in", "into", "onto"].contains(&word.as_str()) {
            if words.get(i + 1).is_some_and(|w| ["it", "there", "them"].contains(&bare(w).as_str())) {
                return Vec::new();
            }
            if the_next {
                places.push(phrase_at(i + 2));
            }
        }
    }
    let compares = |phrase: &String| phrase.split(' ').any(crate::reasoning::is_comparison);
    moved.retain(|phrase| !phrase.is_empty() && compares(phrase) && !places.contains(phrase));
    moved
}

/// The kinds of place (a label's last word) a put's goal line may not name now: those what is
/// left of the task puts something on or in ("on the plate", "into the drawer") that no box
/// in memory is of, since the step cannot put there yet.
fn refused_places(inputs: &StepInputs<'_>) -> Vec<String> {
    let Some(task) = inputs.task else { return Vec::new() };
    let seen = |kind: &str| inputs.candidates.iter().any(|c| class_of(&c.label).eq_ignore_ascii_case(kind));
    crate::progress::places(task).into_iter().filter(|place| !seen(place)).collect()
}

/// The kinds of place (a label's last word) memory holds boxes of and the put skill `name` may
/// put on none of now: the next part names another kind ([`crate::progress::next_places`]), or
/// the robot refuses them. Told "put the leftmost block on the largest block" with the plate in
/// memory, the 1.5B said "put the black block on the plate" and its call, bound to a block,
/// took the wrong one (`unstack-then-two-stacks`, eval-results/19f8608/q15-long-bound).
fn unfit_places(name: &str, inputs: &StepInputs<'_>) -> Vec<String> {
    let mut kinds: Vec<String> = Vec::new();
    for candidate in inputs.candidates {
        let kind = class_of(&candidate.label).to_ascii_lowercase();
        let of_kind = |c: &&Candidate| class_of(&c.label).eq_ignore_ascii_case(&kind);
        if !kinds.contains(&kind)
            && !inputs.candidates.iter().filter(of_kind).any(|c| (inputs.feasible)(name, Some(&c.label)))
        {
            kinds.push(kind);
        }
    }
    kinds
}

/// What the writer's goal line says after [`NEXT`] before a call of the skill, as a regular
/// expression: its verb ("pick", "detect"), or "call NAME" for a skill that names no object
/// (`taskFinish`'s goal line says the task is done instead, under the free branch), followed by
/// [`AFTER_WORDS`].
fn goal_lead(name: &str, function: &Value) -> String {
    let names_object = crate::schema::OBJECT_ARGUMENTS
        .iter()
        .any(|field| function.pointer(&format!("/parameters/properties/{field}")).is_some());
    let words = if names_object { verb(name).to_string() } else { format!("call {name}") };
    // Either case of the first letter: "Open" announces an open as "open" does.
    let mut chars = words.chars();
    let first = chars.next().map(|c| format!("[{}{}]", c.to_lowercase(), c.to_uppercase())).unwrap_or_default();
    format!("{first}{}", regex_escape(chars.as_str()))
}

/// The rest of a goal line after a skill's words, glued to them or not: "pick." and "pickup"
/// announce a pick as "pick the block" does. Masked off a skill's words, the 1.5B glued them to
/// what it wanted to write ("next I pick." then a put, "openthe drawer" then a pick, "detectBlock").
const AFTER_WORDS: &str = "[^\\n]*";

/// A goal line that runs on into the parameter line or the call, as a regular expression: none
/// may. The 0.5B wrote "...next I put the green block on or into the plate. Parameters: the
/// green block's box is [..]. action]{..." until the line's token bound cut it, and a line cut
/// by its bound ends whichever branch it still could have matched: a put on the yellow block
/// (`blue-on-red-green-on-plate`, 18 of its 182 steps on the suite ran on so, seed 1, d338af1).
const RUN_ON: &str = "[^\\n]*(?:Parameters:|action\\])[^\\n]*";

/// Each goal pattern with its pick and the tool the goal calls on it: every skill that takes a
/// detected box, over every pick whose object the skill may act on now.
fn grounded_picks<'a>(inputs: &StepInputs<'a>) -> Vec<(String, GoalPick, &'a Value)> {
    let picks = goal_picks(inputs.candidates);
    let mut out: Vec<(String, GoalPick, &Value)> = Vec::new();
    for tool in inputs.tools {
        let function = tool.get("function").unwrap_or(tool);
        let Some(name) = function.get("name").and_then(Value::as_str) else { continue };
        if (inputs.sources)(name).is_empty() || !(inputs.feasible)(name, None) {
            continue;
        }
        for pick in &picks {
            let pattern = goal_pattern(name, &pick.phrase);
            // A label that reads as a property ("largest block") is offered once.
            if (inputs.feasible)(name, Some(&pick.chosen.label)) && !out.iter().any(|(p, ..)| *p == pattern) {
                out.push((pattern, pick.clone(), tool));
            }
        }
    }
    out
}

/// One JSON Schema for the call object: a branch per skill (per remembered box for the skills
/// that take one), each fixing `name` and holding that skill's own `parameters`.
pub fn calls_schema(inputs: &StepInputs<'_>) -> Value {
    let mut branches = call_branches(inputs);
    if branches.is_empty() {
        // Every skill needs a detected box and none was detected (a robot without a detection
        // skill): offer them with their own schemas rather than nothing; the box check then
        // refuses any box no detection returned, with feedback, before anything moves.
        for tool in inputs.tools {
            let function = tool.get("function").unwrap_or(tool);
            let Some(name) = function.get("name").and_then(Value::as_str) else { continue };
            let parameters = function.get("parameters").cloned().unwrap_or_else(|| json!({"type": "object"}));
            branches.push(branch(name, parameters));
        }
    }
    json!({"x-guidance": json_layout(), "anyOf": branches})
}

/// The call objects feasible now: a branch per skill (per remembered box for the skills that
/// take one); none for a skill that needs a box memory does not hold.
fn call_branches(inputs: &StepInputs<'_>) -> Vec<Value> {
    let mut branches = Vec::new();
    for tool in inputs.tools {
        let function = tool.get("function").unwrap_or(tool);
        let Some(name) = function.get("name").and_then(Value::as_str) else { continue };
        if !(inputs.feasible)(name, None) {
            continue;
        }
        let mut parameters = function.get("parameters").cloned().unwrap_or_else(|| json!({"type": "object"}));
        if let (Some(held), Some(field)) =
            (inputs.held, parameters.pointer_mut(&format!("/properties/{HELD_ARGUMENT}")))
        {
            *field = json!({"const": held});
        }
        let asked =
            crate::schema::OBJECT_ARGUMENTS.iter().find(|f| parameters.pointer(&format!("/properties/{f}")).is_some());
        if let Some(looked) = inputs.looked.filter(|q| q.skill == name)
            && let Some(field) =
                asked.and_then(|f| parameters.pointer_mut(&format!("/properties/{f}"))).and_then(Value::as_object_mut)
        {
            match looked.allowed {
                Some(allowed) => {
                    let offered: Vec<&String> =
                        allowed.iter().filter(|q| !crate::queries::is_refused(q, looked.refused)).collect();
                    if offered.is_empty() {
                        continue;
                    }
                    field.insert("enum".into(), json!(offered));
                }
                None => {
                    field.insert("pattern".into(), Value::from(format!("^{}$", other_than(looked.refused))));
                }
            }
        }
        let present = |field: &str| parameters.pointer(&format!("/properties/{field}")).is_some();
        let sources: Vec<DetectionSource> = (inputs.sources)(name).into_iter().filter(|s| present(&s.field)).collect();
        let candidates: Vec<Candidate> =
            inputs.candidates.iter().filter(|c| (inputs.feasible)(name, Some(&c.label))).cloned().collect();
        for arguments in argument_branches(&parameters, &sources, &candidates) {
            branches.push(branch(name, arguments));
        }
    }
    branches
}

/// The characters of an object's name: what a detection query may hold. The 1.5B asked for
/// "red button, green block" at once (nothing is labelled so) and ended a query with `}}`.
const NAME_CHARS: &str = "A-Za-z0-9 '\\-";

/// A regular expression of every name ([`NAME_CHARS`]) that neither is nor starts with one of
/// `words`, nor is the first words of one, in any letter case: down the tree of their letters,
/// a text that turns off at some letter or stops short of every word's end, but not at a space
/// inside one. A query that starts with a refused one ("bowl to get the boxes I need") looks
/// for the same thing in more words; one of its first words ("red" once the red button was
/// found, "green" once the green block was) looks for less, and the 1.5B asked such queries
/// three times on one task (`press-then-green-on-blue`, eval-results/996a95e). JSON Schema has no "none
/// of these strings" the decoder honours; a pattern it does (an empty text is left to
/// `minLength`).
fn other_than(words: &[String]) -> String {
    fn escaped(c: char) -> String {
        if "\\]^-[".contains(c) { format!("\\{c}") } else { c.to_string() }
    }
    // Every name character but `taken` (any case), as a class.
    fn turning_off(taken: &[char]) -> String {
        let all = ('a'..='z').chain('A'..='Z').chain('0'..='9').chain([' ', '\'', '-']);
        let left: String = all.filter(|c| !taken.iter().any(|t| letters(*t).contains(c))).map(escaped).collect();
        format!("[{left}]")
    }
    // `None`: every text down this branch starts with a refused word.
    fn rest(words: &[Vec<char>], depth: usize) -> Option<String> {
        if words.iter().any(|w| w.len() == depth) {
            return None;
        }
        // The text so far is a refused word's first words ("red" of "red button"): it may not
        // end here.
        let inside = words.iter().any(|w| w.get(depth) == Some(&' '));
        let mut next: Vec<char> = words.iter().filter_map(|w| w.get(depth).copied()).collect();
        next.sort_unstable();
        next.dedup();
        let mut ways = vec![format!("{}[{NAME_CHARS}]*", turning_off(&next))];
        for c in &next {
            let on: Vec<Vec<char>> = words.iter().filter(|w| w.get(depth) == Some(c)).cloned().collect();
            if let Some(after) = rest(&on, depth + 1) {
                ways.push(format!("{}{after}", any_case(*c)));
            }
        }
        Some(format!("(?:{}){}", ways.join("|"), if inside { "" } else { "?" }))
    }
    let words: Vec<Vec<char>> = words.iter().map(|w| w.to_ascii_lowercase().chars().collect()).collect();
    rest(&words, 0).unwrap_or_default()
}

/// Both letter cases of `c` (just `c` when it has none).
fn letters(c: char) -> Vec<char> {
    let mut both = vec![c.to_ascii_lowercase(), c.to_ascii_uppercase()];
    both.dedup();
    both
}

/// `c` in either letter case, as a regular expression (a class for a letter, `c` escaped
/// otherwise).
fn any_case(c: char) -> String {
    if c.is_ascii_alphabetic() {
        format!("[{}]", letters(c).into_iter().collect::<String>())
    } else {
        regex_escape(&c.to_string())
    }
}

/// The goal-line words that announce a detection of `query`, of a query starting with it
/// ("detect \"block\"", "detect \"block to get\"") or of its first words ("detect \"red\""
/// for "red button"), any case, as a regular expression.
fn announces(query: &str) -> String {
    let quoted = |text: &str| text.chars().map(any_case).collect::<String>();
    let mut ways = vec![format!("[^\\n]*\"{}[^\\n]*", quoted(query))];
    for (at, _) in query.match_indices(' ') {
        ways.push(format!("[^\\n]*\"{}\"[^\\n]*", quoted(&query[..at])));
    }
    ways.join("|")
}

/// The call object of skill `name` with `arguments` as its arguments' schema.
fn branch(name: &str, arguments: Value) -> Value {
    json!({
        "type": "object",
        "properties": {"name": {"const": name}, "arguments": arguments},
        "required": ["name", "arguments"],
        "additionalProperties": false,
    })
}

/// The argument schemas a skill may be called with: its own, or one per remembered box with
/// the box (and its label) fixed; none when it needs a box and memory has none.
fn argument_branches(parameters: &Value, sources: &[DetectionSource], candidates: &[Candidate]) -> Vec<Value> {
    let Some(source) = sources.first() else { return vec![parameters.clone()] };
    let mut branches: Vec<Value> = Vec::new();
    for candidate in candidates {
        let mut fixed = parameters.clone();
        let properties = fixed.get_mut("properties").and_then(Value::as_object_mut).expect("checked present");
        properties.insert(source.field.clone(), json!({"const": candidate.box_json()}));
        if let Some(label) = &source.label {
            properties.insert(label.clone(), json!({"enum": names_for(&candidate.label)}));
        }
        // Further detection-sourced fields (none in the shipped packs) take any remembered box.
        for other in &sources[1..] {
            let boxes: Vec<Value> = candidates.iter().map(Candidate::box_json).collect();
            properties.insert(other.field.clone(), json!({"enum": boxes}));
        }
        if !branches.contains(&fixed) {
            branches.push(fixed);
        }
    }
    branches
}
