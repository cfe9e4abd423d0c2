//! The grammar a reply is decoded under, built from the request's own tools and format
//! (llguidance Lark with embedded JSON Schemas, the same machinery as the planner's step
//! grammar). A call is one JSON object, `{"name": TOOL, "arguments": {...}}`, written the way
//! the model writes it: between `<tool_call>` tags as Qwen2.5's chat template teaches, in a
//! ```` ```json ```` fence, as the planner's `[action]`, or bare (Qwen2.5-Coder-1.5B writes
//! its calls bare: without recognising that, `auto` got no call from it at all,
//! docs/serving.md).
//!
//! - `tool_choice: auto`: free text that never contains the head of a call object
//!   (`{"name": "`), or free text up to that head followed by one call and, optionally, the
//!   closing tag or fence. The model chooses by writing, or not writing, a call object; once it
//!   has begun one, only a call of a given tool whose arguments validate can follow, and the
//!   reply ends after it.
//! - `required` / a named function: `<tool_call>` and the call alone, of any tool / of that tool.
//! - `none`: the free text alone (no call object can be begun).
//! - `response_format`: JSON valid for the schema (`json_object`: any object).
//!
//! A request with none of these decodes unconstrained.

use super::request::{ChatRequest, ResponseFormat, ToolChoice};
use crate::planner::grammar::json_layout;
use serde_json::{Value, json};

/// The tag a chat template teaches to open a call with.
pub const OPEN: &str = "<tool_call>";
/// How a call object begins, before the tool's name, when the grammar writes it.
const HEAD: &str = "{\"name\": \"";
/// What may close a call after its object: the tag, the fence, the planner's `[/action]`
/// (any whitespace before the first two).
pub const CLOSERS: [&str; 3] = ["\n</tool_call>", "\n```", "[/action]"];

/// Free text without a call's head (`{"name": "`, any whitespace between its parts), and free
/// text ending with one (lazy: it ends there).
const TEXT: &str = "TEXT: /(.|\\n)*/ & ~/(.|\\n)*\\{\\s*\"name\"\\s*:\\s*\"(.|\\n)*/\n\
                    before[lazy]: /(.|\\n)*\\{\\s*\"name\"\\s*:\\s*\"/";

/// The Lark grammar for `request`; `None`: no constraint.
pub fn build(request: &ChatRequest) -> Option<String> {
    let tools = !request.parameters.is_empty();
    let close = format!("/{GAP}<\\/tool_call>/ | /{GAP}```/ | \"[/action]\"");
    let head = lark_string(&format!("{OPEN}\n{HEAD}"));
    let tag = lark_string("\n</tool_call>");
    match (&request.tool_choice, &request.response_format) {
        (ToolChoice::Auto, _) if tools => {
            Some(format!("start: text | before tail ({close})?\ntext: TEXT\n{TEXT}\n{}", tails(request, None)))
        }
        (ToolChoice::Required, _) if tools => Some(format!("start: {head} tail {tag}\n{}", tails(request, None))),
        (ToolChoice::Named(name), _) => Some(format!("start: {head} tail {tag}\n{}", tails(request, Some(name)))),
        (_, ResponseFormat::JsonObject) => Some(json_answer(&json!({"type": "object"}))),
        (_, ResponseFormat::JsonSchema(schema)) => Some(json_answer(schema)),
        (ToolChoice::None, ResponseFormat::Text) if tools => Some(format!("start: text\ntext: TEXT\n{TEXT}\n")),
        _ => None,
    }
}

/// The whitespace a call may have between two of its parts: none, a space, or a line break and
/// an indent: the model's own layout, compact or pretty-printed, but never a run of blank
/// space (a small model, let write any whitespace, can write nothing else until its budget).
const GAP: &str = "( |\\n {0,24})?";

/// The layout of a call's arguments (llguidance's `x-guidance`): between any two tokens a
/// [`GAP`].
fn call_layout() -> Value {
    json!({"whitespace_pattern": "( |\n {0,24})", "item_separator": ",", "key_separator": ":"})
}

/// The rest of a call after its head, one alternative per tool (or only `only`): the name,
/// then arguments valid for the tool's schema, then the closing brace.
fn tails(request: &ChatRequest, only: Option<&str>) -> String {
    let mut alternatives = Vec::new();
    let mut rules = String::new();
    for (i, (name, parameters)) in
        request.parameters.iter().filter(|(name, _)| only.is_none_or(|o| o == name.as_str())).enumerate()
    {
        // Tool names are letters, digits, '_' and '-' (request.rs): nothing to escape.
        alternatives.push(format!("/{name}\"{GAP},{GAP}\"arguments\"{GAP}:{GAP}/ args_{i} /{GAP}\\}}/"));
        let mut schema = parameters.clone();
        if let Some(object) = schema.as_object_mut() {
            object.insert("x-guidance".into(), call_layout());
        }
        rules.push_str(&format!("args_{i}: %json {schema}\n"));
    }
    format!("tail: {}\n{rules}", alternatives.join(" | "))
}

/// `text` as a Lark string literal.
fn lark_string(text: &str) -> String {
    serde_json::to_string(text).expect("a string serializes")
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
        let bare = "{\"name\": \"add\", \"arguments\": {\"a\": 1, \"b\": 2}}";
        assert!(grammar_accepts(&g, bare).unwrap(), "a bare call");
        assert!(grammar_accepts(&g, &format!("Here:\n```json\n{bare}\n```")).unwrap(), "a fenced call");
        assert!(!grammar_accepts(&g, &bare.replace("1", "\"one\"")).unwrap(), "a bare call is checked too");
        assert!(grammar_accepts(&g, "```json\n{\"city\": \"Oslo\"}\n```").unwrap(), "other JSON is text");
        assert!(grammar_accepts(&g, &format!("Goal: add.\n[action]{bare}[/action]")).unwrap(), "the planner's form");
        let tight = "{\"name\":\"add\",\"arguments\":{\"a\":1,\"b\":2}}";
        assert!(grammar_accepts(&g, tight).unwrap(), "no spaces");
        let runaway = format!("{{\"name\": \"add\", \"arguments\": {{\"a\": 1,{}\"b\": 2}}}}", " ".repeat(40));
        assert!(!grammar_accepts(&g, &runaway).unwrap(), "no run of blank space");
        let pretty = "```json\n{\n  \"name\": \"add\",\n  \"arguments\": {\n    \"a\": 1,\n    \"b\": 2\n  }\n}\n```";
        assert!(grammar_accepts(&g, pretty).unwrap(), "pretty-printed");
        assert!(!grammar_accepts(&g, &pretty.replace("add", "sub")).unwrap(), "pretty-printed, checked");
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
