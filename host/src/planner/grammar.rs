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
use crate::reasoning::{GoalPick, goal_pattern, goal_picks};
use crate::schema::DetectionSource;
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
    #[default]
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
        (Constrain::Full | Constrain::Facts | Constrain::Grounded, Style::Native { reasoning: false }) => {
            "start: \"[action]\" call \"[/action]\"".to_string()
        }
        (Constrain::Full | Constrain::Facts, Style::Native { reasoning: true }) => format!(
            "start: \"Feedback: \" feedback \"\\nGoal: \" goal \"\\nParameters: \" {facts}parameters \"\\n[action]\" call \"[/action]\"\n\
             feedback[max_tokens={line}]: /[^\\n]+/\n\
             goal[max_tokens={line}]: /[^\\n]+/\n\
             parameters[max_tokens={parameters}]: /[^\\n]+/"
        ),
        (Constrain::Full | Constrain::Facts | Constrain::Grounded, Style::Reference) => format!(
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
    let mut branches = Vec::new();
    for tool in inputs.tools {
        let function = tool.get("function").unwrap_or(tool);
        let Some(name) = function.get("name").and_then(Value::as_str) else { continue };
        if !(inputs.feasible)(name, None) {
            continue;
        }
        let parameters = function.get("parameters").cloned().unwrap_or_else(|| json!({"type": "object"}));
        let present = |field: &str| parameters.pointer(&format!("/properties/{field}")).is_some();
        let sources: Vec<DetectionSource> = (inputs.sources)(name).into_iter().filter(|s| present(&s.field)).collect();
        let candidates: Vec<Candidate> =
            inputs.candidates.iter().filter(|c| (inputs.feasible)(name, Some(&c.label))).cloned().collect();
        for arguments in argument_branches(&parameters, &sources, &candidates) {
            branches.push(branch(name, arguments));
        }
    }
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
