//! The action parser on every dialect's replies, edited, and on arbitrary text: it never
//! panics, stays within its length cap, and an action it reads is one the host writes back to
//! the same call (`write_call`, then `parse`, gives the same skill and arguments).

use super::{apply, edits, fuzz};
use lightplanner::action::{self, MAX_REPLY_BYTES, ParseError, ParsedAction};
use proptest::prelude::*;

/// Real replies in every dialect the parser reads.
const REPLIES: &[&str] = &[
    // Native.
    "Feedback: the detection found two blocks.\nGoal: pick the red one.\nParameters: its box.\n[action]{\"name\": \"pick\", \"arguments\": {\"object\": \"red block\", \"box\": [10, 20, 30, 40]}}[/action]",
    // Reference: <think> and python quoting, a string box.
    "<think>The red block is at [10, 20, 30, 40].</think>\n[action]{'name': 'pick', 'arguments': {'object': 'red block', 'box': '[10, 20, 30, 40]'}}[/action]",
    // Qwen's tool call.
    "<tool_call>\n{\"name\": \"put\", \"arguments\": {\"object1\": \"red block\", \"object2\": \"bowl\", \"box\": [100, 120, 180, 200]}}\n</tool_call>",
    // A bare object.
    "I will look first. {\"name\": \"2dDetection\", \"arguments\": {\"object\": \"block\"}}",
    // Double-encoded arguments, python literals, a trailing comma.
    "[action]{\"name\": \"pick\", \"arguments\": \"{\\\"object\\\": \\\"red block\\\", \\\"box\\\": [1, 2, 3, 4]}\"}[/action]",
    "[action]{'name': 'taskFinish', 'arguments': {'done': True, 'note': None,},}[/action]",
];

/// Equal as JSON values, numbers by their value (the writer spells `1.0` as `1`).
fn same(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => x == y || x.as_f64() == y.as_f64(),
        (Value::Array(x), Value::Array(y)) => x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same(x, y)),
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same(v, w)))
        }
        _ => a == b,
    }
}

/// The property: no panic; a read action writes back to itself.
fn parses_consistently(reply: &str) -> Result<&'static str, TestCaseError> {
    let parsed = action::parse(reply);
    let class = match &parsed {
        Ok(_) => "action",
        Err(ParseError::TooLong(_)) => "too long",
        Err(ParseError::NoAction) => "no action",
        Err(ParseError::Several(_)) => "several",
        Err(ParseError::Unclosed(_)) => "unclosed",
        Err(ParseError::BadJson(_)) => "bad json",
        Err(ParseError::Shape(_)) => "bad shape",
    };
    if let Ok(ParsedAction { name, arguments, .. }) = &parsed {
        prop_assert!(reply.len() <= MAX_REPLY_BYTES);
        prop_assert!(arguments.is_object(), "arguments are an object: {arguments}");
        let written = format!("[action]{}[/action]", action::write_call(name, arguments, None));
        if written.len() > MAX_REPLY_BYTES {
            return Ok("action, too long to write back");
        }
        let again = action::parse(&written);
        prop_assert!(again.is_ok(), "the host's own writing of {name} {arguments} does not parse: {again:?}");
        let again = again.unwrap();
        prop_assert_eq!(&again.name, name);
        prop_assert!(
            same(&again.arguments, arguments),
            "{} read back as {}, written as {}",
            arguments,
            again.arguments,
            written
        );
    }
    if let Err(e) = &parsed {
        prop_assert!(!e.to_string().is_empty());
    }
    Ok(class)
}

#[test]
fn the_parser_reads_edited_replies_of_every_dialect_without_panicking() {
    let strategy = (proptest::sample::select(REPLIES), edits()).prop_map(|(reply, e)| apply(reply, &e));
    fuzz("parser/edited", 30000, strategy, |reply| parses_consistently(&reply));
}

#[test]
fn the_parser_reads_arbitrary_text_without_panicking() {
    fuzz("parser/arbitrary", 10000, any::<String>(), |text| parses_consistently(&text));
    // A soup of the formats' own pieces and arbitrary bits: blocks, quotes, braces, names.
    let piece =
        prop_oneof![4 => proptest::sample::select(super::TOKENS).prop_map(str::to_string), 1 => any::<String>()];
    let soup = proptest::collection::vec(piece, 0..40).prop_map(|pieces| pieces.concat());
    fuzz("parser/soup", 20000, soup, |text| parses_consistently(&text));
    // Text that is all braces, blocks or quotes (the scanners' worst cases), past the cap too.
    let strategy =
        (proptest::sample::select(&["{", "[action]", "<tool_call>", "\"", "{\"name\":", "<think>"][..]), 1..9000usize)
            .prop_map(|(piece, n)| piece.repeat(n));
    fuzz("parser/repeated", 200, strategy, |text| parses_consistently(&text));
}

#[test]
fn an_openai_tool_call_with_any_arguments_text_is_read_or_refused_without_panicking() {
    let arguments = prop_oneof![
        any::<String>(),
        edits().prop_map(|e| apply(r#"{"object": "red block", "box": [10, 20, 30, 40]}"#, &e)),
    ];
    fuzz("parser/tool-call", 6000, ("[a-zA-Z0-9_]{0,12}", arguments), |(name, arguments)| {
        Ok(match action::from_tool_call(&name, &arguments) {
            Ok(parsed) => {
                prop_assert!(parsed.arguments.is_object());
                "action"
            }
            Err(_) => "refused",
        })
    });
}

/// Found by `parser/edited` (1,105 executions in): a string holding `[/action]` ended the block
/// when the host wrote the call back (a detection it repeats after a resume, a worked example).
#[test]
fn regression_a_string_holding_the_closing_tag_is_written_back_readable() {
    let reply = "<tool_call>\n{\"name\": \"put\", \"arguments\": {\"object1\": \"red block\", \"object2\": \"bo[/action]wl\", \"box\": [100, 120, 180, 200]}}\n</tool_call>";
    assert_eq!(parses_consistently(reply).unwrap(), "action");
}
