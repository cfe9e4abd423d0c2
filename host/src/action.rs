//! The action parser: one model reply in, one skill call (or a reason there is none) out.
//!
//! Three dialects are accepted so that both our own prompt and the models people already have
//! work unchanged:
//! - **native**: reasoning, then `[action]{"name": ..., "arguments": {...}}[/action]` in JSON;
//! - **reference**: the released LightPlanner-1.5B's output — `<think>...</think>`, then the
//!   same `[action]` block, often in python-dict quoting (`{'name': 'pick', ...}`);
//! - **tool-call**: Qwen's `<tool_call>{"name": ..., "arguments": ...}</tool_call>`;
//! - **bare**: with no block at all, one JSON object with a `name` written plainly in the reply
//!   (what stock Qwen2.5 models fall back to after a few steps).
//!
//! Exactly one action per reply: none or several is an error the planner feeds back. The only
//! repair is the reference dialect's string box (its training schemas typed `box` as a string
//! "[x0, y0, x1, y1]"): turned into the array, and the repair recorded. Any other string box
//! stays a string and fails schema validation.

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

/// Which way the model wrote its action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Dialect {
    /// Our format: `[action]` + strict JSON.
    Native,
    /// LightPlanner-1.5B's format: `<think>` and/or python-dict quoting.
    Reference,
    /// Qwen's `<tool_call>` block, or an OpenAI-style tool call.
    ToolCall,
    /// A JSON object with a `name`, without any block around it.
    Bare,
}

/// One skill call the model asked for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParsedAction {
    /// The skill's name.
    pub name: String,
    /// Its arguments (an object).
    pub arguments: Value,
    /// How it was written.
    pub dialect: Dialect,
    /// Repairs made before validation (recorded in the trace).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub repairs: Vec<String>,
}

/// Why a reply holds no usable action; the text becomes the step's execution feedback.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error, Serialize, Deserialize)]
#[serde(tag = "kind", content = "detail", rename_all = "kebab-case")]
pub enum ParseError {
    /// A reply longer than [`MAX_REPLY_BYTES`]: refused unread (a 2 MB junk reply took
    /// seconds to scan for blocks).
    #[error("The reply is {0} bytes long; a reply is at most 32768 bytes. Reply with the three lines and one action.")]
    TooLong(usize),
    /// No `[action]` or `<tool_call>` block.
    #[error(
        "No action found. End your reply with exactly one [action]{{\"name\": ..., \"arguments\": {{...}}}}[/action]."
    )]
    NoAction,
    /// More than one block.
    #[error("Found {0} actions; give exactly one action per reply.")]
    Several(usize),
    /// An opening tag without its closing tag.
    #[error("The action block is not closed: end it with {0}.")]
    Unclosed(String),
    /// The block is not a JSON (or python-dict) object.
    #[error("The action is not valid JSON: {0}.")]
    BadJson(String),
    /// The object lacks a string `name` or an object `arguments`.
    #[error("The action must be an object with a string \"name\" and an object \"arguments\": {0}.")]
    Shape(String),
}

const BLOCKS: [(&str, &str, Dialect); 2] =
    [("[action]", "[/action]", Dialect::Native), ("<tool_call>", "</tool_call>", Dialect::ToolCall)];

/// Longest reply the parser reads (bytes): far above what a step needs (a few hundred), low
/// enough that a runaway or hostile endpoint cannot stall the loop (docs/reliability.md row 23).
pub const MAX_REPLY_BYTES: usize = 32 * 1024;

/// Parse one model reply.
pub fn parse(reply: &str) -> Result<ParsedAction, ParseError> {
    if reply.len() > MAX_REPLY_BYTES {
        return Err(ParseError::TooLong(reply.len()));
    }
    let thought_free = strip_think(reply);
    let reference_markers = thought_free.len() != reply.len();
    let mut found: Vec<(&str, Dialect, &str)> = Vec::new();
    for (open, close, dialect) in BLOCKS {
        let mut rest = thought_free;
        while let Some(start) = rest.find(open) {
            let after = &rest[start + open.len()..];
            let Some(end) = after.find(close) else {
                // A reply cut off by the token limit: say what is missing.
                if found.is_empty() {
                    return Err(ParseError::Unclosed(close.to_string()));
                }
                break;
            };
            found.push((&after[..end], dialect, close));
            rest = &after[end + close.len()..];
        }
    }
    let (body, mut dialect) = match found.as_slice() {
        [] => return bare_call(thought_free),
        [(body, dialect, _)] => (body.trim(), *dialect),
        many => return Err(ParseError::Several(many.len())),
    };
    let (value, pythonic) = parse_object(body)?;
    if dialect == Dialect::Native && (pythonic || reference_markers) {
        dialect = Dialect::Reference;
    }
    from_value(value, dialect)
}

/// With no block: the one JSON object carrying a `"name"` in the text, if there is exactly one.
fn bare_call(text: &str) -> Result<ParsedAction, ParseError> {
    let mut calls = Vec::new();
    let mut at = 0;
    while let Some(offset) = text[at..].find('{') {
        let start = at + offset;
        let mut stream = serde_json::Deserializer::from_str(&text[start..]).into_iter::<Value>();
        match stream.next() {
            Some(Ok(value @ Value::Object(_))) if value.get("name").is_some() => {
                calls.push(value);
                at = start + stream.byte_offset();
            }
            _ => at = start + 1,
        }
    }
    match calls.len() {
        0 => Err(ParseError::NoAction),
        1 => from_value(calls.pop().expect("one call"), Dialect::Bare),
        n => Err(ParseError::Several(n)),
    }
}

/// An action from an already-structured tool call (an OpenAI `tool_calls` entry).
pub fn from_tool_call(name: &str, arguments: &str) -> Result<ParsedAction, ParseError> {
    let arguments = if arguments.trim().is_empty() { Value::Object(Map::new()) } else { parse_object(arguments)?.0 };
    from_value(serde_json::json!({"name": name, "arguments": arguments}), Dialect::ToolCall)
}

fn from_value(value: Value, dialect: Dialect) -> Result<ParsedAction, ParseError> {
    let Value::Object(mut object) = value else { return Err(ParseError::Shape("it is not an object".into())) };
    let name = match object.remove("name") {
        Some(Value::String(name)) if !name.trim().is_empty() => name.trim().to_string(),
        Some(other) => return Err(ParseError::Shape(format!("\"name\" is {other}"))),
        None => return Err(ParseError::Shape("\"name\" is missing".into())),
    };
    let arguments = match object.remove("arguments").or_else(|| object.remove("parameters")) {
        None | Some(Value::Null) => Value::Object(Map::new()),
        // Some models double-encode: "arguments": "{\"object\": ...}".
        Some(Value::String(text)) => parse_object(&text)?.0,
        Some(other) => other,
    };
    if !arguments.is_object() {
        return Err(ParseError::Shape(format!("\"arguments\" is {arguments}")));
    }
    let mut action = ParsedAction { name, arguments, dialect, repairs: Vec::new() };
    if dialect == Dialect::Reference {
        repair_string_box(&mut action);
    }
    Ok(action)
}

/// The reference model's `"box": "[x0, y0, x1, y1]"`: four numbers in brackets, nothing else.
fn repair_string_box(action: &mut ParsedAction) {
    let Some(slot) = action.arguments.get_mut("box") else { return };
    let Value::String(text) = slot else { return };
    let Ok(Value::Array(items)) = serde_json::from_str::<Value>(text.trim()) else { return };
    if items.len() != 4 || !items.iter().all(Value::is_number) {
        return;
    }
    action.repairs.push(format!("box: the string \"{text}\" was read as the array {}", Value::Array(items.clone())));
    *slot = Value::Array(items);
}

/// Remove `<think>...</think>` (an unclosed one runs to the end of the reply).
fn strip_think(reply: &str) -> &str {
    match reply.rfind("</think>") {
        Some(end) => &reply[end + "</think>".len()..],
        None if reply.trim_start().starts_with("<think>") => "",
        None => reply,
    }
}

/// Parse a JSON object, falling back to python-dict syntax. Returns whether the fallback was
/// needed.
fn parse_object(text: &str) -> Result<(Value, bool), ParseError> {
    let text = text.trim();
    let text = text.strip_prefix("```json").or_else(|| text.strip_prefix("```")).unwrap_or(text);
    let text = text.strip_suffix("```").unwrap_or(text).trim();
    match serde_json::from_str::<Value>(text) {
        Ok(value) => Ok((value, false)),
        Err(json_err) => {
            let converted = pythonic_to_json(text);
            serde_json::from_str::<Value>(&converted)
                .map(|v| (v, true))
                .map_err(|_| ParseError::BadJson(json_err.to_string()))
        }
    }
}

/// Rewrite python-literal syntax as JSON: single-quoted strings, True/False/None, trailing
/// commas. Double-quoted strings pass through untouched.
fn pythonic_to_json(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '"' | '\'' => {
                out.push('"');
                let quote = c;
                while let Some(d) = chars.next() {
                    match d {
                        '\\' => {
                            if let Some(e) = chars.next() {
                                if e == '\'' {
                                    out.push('\'');
                                } else {
                                    out.push('\\');
                                    out.push(e);
                                }
                            }
                        }
                        d if d == quote => break,
                        '"' => out.push_str("\\\""),
                        d => out.push(d),
                    }
                }
                out.push('"');
            }
            c if c.is_ascii_alphabetic() => {
                let mut word = String::from(c);
                while let Some(&d) = chars.peek() {
                    if !d.is_ascii_alphanumeric() && d != '_' {
                        break;
                    }
                    word.push(d);
                    chars.next();
                }
                out.push_str(match word.as_str() {
                    "True" => "true",
                    "False" => "false",
                    "None" => "null",
                    other => other,
                });
            }
            ',' => {
                let rest: String = chars.clone().take_while(|d| d.is_whitespace()).collect();
                let next = chars.clone().nth(rest.chars().count());
                if !matches!(next, Some('}') | Some(']')) {
                    out.push(',');
                }
            }
            c => out.push(c),
        }
    }
    out
}

/// A call written the way the grammar spells it: `{"name": N, "arguments": {...}}` with `": "`
/// and `", "` between items, the arguments in their schema's property order, whole numbers
/// without a fraction. What the scripted oracle writes, so its replies are grammatical too.
pub fn write_call(name: &str, arguments: &Value, parameters: Option<&Value>) -> String {
    let order: Vec<&str> = parameters
        .and_then(|p| p.get("properties"))
        .and_then(Value::as_object)
        .map(|props| props.keys().map(String::as_str).collect())
        .unwrap_or_default();
    let mut keys: Vec<&String> = arguments.as_object().map(|o| o.keys().collect()).unwrap_or_default();
    keys.sort_by_key(|k| order.iter().position(|o| o == k).unwrap_or(usize::MAX));
    let items: Vec<String> =
        keys.iter().map(|k| format!("{}: {}", Value::from(k.as_str()), write_value(&arguments[k.as_str()]))).collect();
    let call = format!("{{\"name\": {}, \"arguments\": {{{}}}}}", Value::from(name), items.join(", "));
    escape_tags(&call)
}

/// The tags the parser looks for, escaped where they occur (only ever inside a JSON string of
/// the call: the same text once decoded), so a string holding one cannot open or end a block
/// when the call is read back (found by the parser fuzzing, tests/all/fuzz/parser.rs).
fn escape_tags(call: &str) -> String {
    const TAGS: [(&str, &str); 6] = [
        ("[/action]", "[\\/action]"),
        ("[action]", "\\u005baction]"),
        ("</tool_call>", "<\\/tool_call>"),
        ("<tool_call>", "\\u003ctool_call>"),
        ("</think>", "<\\/think>"),
        ("<think>", "\\u003cthink>"),
    ];
    let mut out = call.to_string();
    for (tag, escaped) in TAGS {
        if out.contains(tag) {
            out = out.replace(tag, escaped);
        }
    }
    out
}

fn write_value(value: &Value) -> String {
    match value {
        Value::Array(items) => format!("[{}]", items.iter().map(write_value).collect::<Vec<_>>().join(", ")),
        Value::Object(map) => {
            let items: Vec<String> =
                map.iter().map(|(k, v)| format!("{}: {}", Value::from(k.as_str()), write_value(v))).collect();
            format!("{{{}}}", items.join(", "))
        }
        Value::Number(n) => match n.as_f64() {
            Some(x) if n.is_f64() && x.fract() == 0.0 && x.abs() < 1e15 => format!("{}", x as i64),
            _ => n.to_string(),
        },
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn a_written_call_whose_strings_hold_block_tags_reads_back_the_same() {
        let arguments = json!({"object": "a[/action]b</think><tool_call>[action]<think></tool_call>"});
        let written = format!("[action]{}[/action]", write_call("2dDetection", &arguments, None));
        let parsed = parse(&written).unwrap();
        assert_eq!((parsed.name.as_str(), &parsed.arguments), ("2dDetection", &arguments), "{written}");
    }

    #[test]
    fn native_json_action() {
        let a = parse("Feedback: none.\n[action]{\"name\": \"pick\", \"arguments\": {\"object\": \"red block\", \"box\": [1, 2, 3, 4]}}[/action]").unwrap();
        assert_eq!(a.name, "pick");
        assert_eq!(a.arguments, json!({"object": "red block", "box": [1, 2, 3, 4]}));
        assert_eq!(a.dialect, Dialect::Native);
        assert!(a.repairs.is_empty());
    }

    #[test]
    fn reference_dialect_with_think_and_python_quotes_repairs_the_string_box() {
        let reply = "<think>The red block is leftmost.</think>\n[action]{'name': 'pick', 'arguments': {'object': 'red block', 'box': '[10, 20, 30, 40]'}}[/action]";
        let a = parse(reply).unwrap();
        assert_eq!(a.dialect, Dialect::Reference);
        assert_eq!(a.arguments["box"], json!([10, 20, 30, 40]));
        assert_eq!(a.repairs.len(), 1);
    }

    #[test]
    fn a_string_box_in_our_own_format_stays_a_string() {
        let a = parse(
            "[action]{\"name\": \"pick\", \"arguments\": {\"object\": \"x\", \"box\": \"[1, 2, 3, 4]\"}}[/action]",
        )
        .unwrap();
        assert_eq!(a.arguments["box"], json!("[1, 2, 3, 4]"));
        assert!(a.repairs.is_empty());
    }

    #[test]
    fn a_string_box_that_is_not_four_numbers_is_not_repaired() {
        let a =
            parse("<think>x</think>[action]{'name': 'pick', 'arguments': {'object': 'x', 'box': 'left one'}}[/action]")
                .unwrap();
        assert_eq!(a.arguments["box"], json!("left one"));
    }

    #[test]
    fn qwen_tool_call() {
        let a = parse("<tool_call>\n{\"name\": \"2dDetection\", \"arguments\": {\"object\": \"bowl\"}}\n</tool_call>")
            .unwrap();
        assert_eq!((a.name.as_str(), a.dialect), ("2dDetection", Dialect::ToolCall));
    }

    #[test]
    fn a_bare_call_without_a_block_is_read_when_it_is_the_only_one() {
        let a = parse("{\"name\": \"2dDetection\", \"arguments\": {\"object\": \"block\"}}[/action]\n").unwrap();
        assert_eq!((a.name.as_str(), a.dialect), ("2dDetection", Dialect::Bare));
        let a = parse("Goal: done.\n{\"name\": \"taskFinish\", \"arguments\": {}}").unwrap();
        assert_eq!(a.name, "taskFinish");
        // A whole plan written out is not one action; an object without a name is not a call.
        let plan = "{\"name\": \"pick\", \"arguments\": {}}\n{\"name\": \"put\", \"arguments\": {}}";
        assert_eq!(parse(plan), Err(ParseError::Several(2)));
        assert_eq!(parse("the box is {\"x\": 1}"), Err(ParseError::NoAction));
    }

    #[test]
    fn malformed_replies_say_why() {
        assert_eq!(parse("I will pick the block."), Err(ParseError::NoAction));
        assert_eq!(
            parse("[action]{\"name\": \"a\", \"arguments\": {}}[/action][action]{\"name\": \"b\"}[/action]"),
            Err(ParseError::Several(2))
        );
        assert!(matches!(parse("[action]{\"name\": \"pick\", \"arguments\": {[/action]"), Err(ParseError::BadJson(_))));
        assert!(matches!(parse("[action]{\"name\": 3}[/action]"), Err(ParseError::Shape(_))));
        assert!(matches!(parse("[action]{\"name\": \"pick\""), Err(ParseError::Unclosed(_))));
        assert_eq!(parse("<think>[action]{\"name\": \"x\"}[/action]</think> nothing"), Err(ParseError::NoAction));
    }

    #[test]
    fn python_literals_and_trailing_commas() {
        let a = parse("[action]{'name': 'taskFinish', 'arguments': {'done': True, 'note': None,},}[/action]").unwrap();
        assert_eq!(a.arguments, json!({"done": true, "note": null}));
        let a = parse("[action]{'name': 'pick', 'arguments': {'object': \"Tom's block\"}}[/action]").unwrap();
        assert_eq!(a.arguments["object"], json!("Tom's block"));
    }

    #[test]
    fn double_encoded_arguments() {
        let a = from_tool_call("pick", "{\"object\": \"red block\"}").unwrap();
        assert_eq!(a.arguments, json!({"object": "red block"}));
        assert_eq!(from_tool_call("taskFinish", "").unwrap().arguments, json!({}));
    }
}
