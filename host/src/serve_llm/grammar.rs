//! The grammar a reply is decoded under, built from the request's own tools and format
//! (llguidance Lark with embedded JSON Schemas, the same machinery as the planner's step
//! grammar). A call is written as the Qwen2.5 chat template teaches it:
//!
//! ```text
//! <tool_call>
//! {"name": "get_weather", "arguments": {"city": "Paris"}}
//! </tool_call>
//! ```
//!
//! - `tool_choice: auto`: free text that never contains `<tool_call>` and ends the reply, or
//!   free text up to `<tool_call>` followed by one call (the model chooses by writing, or not
//!   writing, the opening tag; once written, only a valid call of a given tool can follow).
//! - `required` / a named function: the call alone, of any tool / of that tool.
//! - `none`: the free text alone (the tag cannot be written).
//! - `response_format`: JSON valid for the schema (`json_object`: any object).
//!
//! A request with none of these decodes unconstrained.

use super::request::{ChatRequest, ResponseFormat, ToolChoice};
use crate::planner::grammar::{branch, json_layout};
use serde_json::{Value, json};

/// The tag that opens a call.
pub const OPEN: &str = "<tool_call>";
/// The tag that closes a call.
pub const CLOSE: &str = "</tool_call>";

/// Free text without the opening tag, and free text ending with it (lazy: it ends at the tag).
const TEXT: &str = "TEXT: /(.|\\n)*/ & ~/(.|\\n)*<tool_call>(.|\\n)*/\n\
                    before[lazy]: /(.|\\n)*<tool_call>\\n/";

/// The Lark grammar for `request`; `None`: no constraint.
pub fn build(request: &ChatRequest) -> Option<String> {
    let tools = !request.parameters.is_empty();
    let calls = |only: Option<&str>| {
        let branches: Vec<Value> = request
            .parameters
            .iter()
            .filter(|(name, _)| only.is_none_or(|o| o == name.as_str()))
            .map(|(name, parameters)| branch(name, parameters.clone()))
            .collect();
        format!("call: %json {}", json!({"x-guidance": json_layout(), "anyOf": branches}))
    };
    let close = format!("\"\\n{CLOSE}\"");
    match (&request.tool_choice, &request.response_format) {
        (ToolChoice::Auto, _) if tools => {
            Some(format!("start: text | before call {close}\ntext: TEXT\n{TEXT}\n{}\n", calls(None)))
        }
        (ToolChoice::Required, _) if tools => Some(format!("start: \"{OPEN}\\n\" call {close}\n{}\n", calls(None))),
        (ToolChoice::Named(name), _) => Some(format!("start: \"{OPEN}\\n\" call {close}\n{}\n", calls(Some(name)))),
        (_, ResponseFormat::JsonObject) => Some(json_answer(&json!({"type": "object"}))),
        (_, ResponseFormat::JsonSchema(schema)) => Some(json_answer(schema)),
        (ToolChoice::None, ResponseFormat::Text) if tools => Some(format!("start: text\ntext: TEXT\n{TEXT}\n")),
        _ => None,
    }
}

/// An answer that is one JSON value of `schema`, in the compact layout.
fn json_answer(schema: &Value) -> String {
    let mut schema = schema.clone();
    if let Some(object) = schema.as_object_mut() {
        object.insert("x-guidance".into(), json_layout());
    }
    format!("start: %json {schema}\n")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::llm::constrain::grammar_accepts;

    fn request(extra: Value) -> ChatRequest {
        let mut body = json!({
            "model": "m",
            "messages": [{"role": "user", "content": "hi"}],
            "tools": [
                {"type": "function", "function": {"name": "get_weather", "parameters": {
                    "type": "object", "properties": {"city": {"type": "string"}}, "required": ["city"],
                    "additionalProperties": false}}},
                {"type": "function", "function": {"name": "add", "parameters": {
                    "type": "object", "properties": {"a": {"type": "integer"}, "b": {"type": "integer"}},
                    "required": ["a", "b"], "additionalProperties": false}}},
            ],
        });
        for (k, v) in extra.as_object().unwrap() {
            body[k] = v.clone();
        }
        super::super::request::parse(&body).unwrap()
    }

    const CALL: &str = "<tool_call>\n{\"name\": \"add\", \"arguments\": {\"a\": 1, \"b\": 2}}\n</tool_call>";

    #[test]
    fn auto_takes_text_or_text_then_one_valid_call() {
        let g = build(&request(json!({}))).unwrap();
        assert!(grammar_accepts(&g, "It is sunny in Paris.").unwrap());
        assert!(grammar_accepts(&g, CALL).unwrap());
        assert!(grammar_accepts(&g, &format!("I will add them.\n{CALL}")).unwrap());
        assert!(!grammar_accepts(&g, &CALL.replace("\"b\": 2", "\"b\": \"2\"")).unwrap(), "b is an integer");
        assert!(!grammar_accepts(&g, &CALL.replace("add", "mul")).unwrap(), "no such tool");
        assert!(!grammar_accepts(&g, &format!("{CALL} and more")).unwrap(), "nothing after the call");
    }

    #[test]
    fn required_named_and_none_mean_what_they_say() {
        let required = build(&request(json!({"tool_choice": "required"}))).unwrap();
        assert!(grammar_accepts(&required, CALL).unwrap());
        assert!(!grammar_accepts(&required, "no call").unwrap());
        let named = build(&request(json!({"tool_choice": {"type": "function", "function": {"name": "get_weather"}}})));
        let named = named.unwrap();
        assert!(!grammar_accepts(&named, CALL).unwrap(), "only get_weather");
        assert!(
            grammar_accepts(
                &named,
                "<tool_call>\n{\"name\": \"get_weather\", \"arguments\": {\"city\": \"Oslo\"}}\n</tool_call>"
            )
            .unwrap()
        );
        let none = build(&request(json!({"tool_choice": "none"}))).unwrap();
        assert!(grammar_accepts(&none, "plain text").unwrap());
        assert!(!grammar_accepts(&none, CALL).unwrap());
    }

    #[test]
    fn a_json_schema_format_takes_only_valid_json() {
        let mut body = json!({"model": "m", "messages": [{"role": "user", "content": "hi"}],
            "response_format": {"type": "json_schema", "json_schema": {"name": "p", "schema": {
                "type": "object", "properties": {"n": {"type": "integer"}}, "required": ["n"]}}}});
        let g = build(&super::super::request::parse(&body).unwrap()).unwrap();
        assert!(grammar_accepts(&g, "{\"n\": 3}").unwrap());
        assert!(!grammar_accepts(&g, "{\"n\": \"3\"}").unwrap());
        body["response_format"] = json!({"type": "text"});
        assert_eq!(build(&super::super::request::parse(&body).unwrap()), None);
    }
}
