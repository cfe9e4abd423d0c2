//! A chat-completions request as OpenAI's API defines it, checked before it is queued: every
//! field we do not support is refused with a 400 that names it (never silently ignored), every
//! tool's `parameters` compiles as a JSON Schema, and the messages are reduced to what a chat
//! template reads (text content, `tool_calls`, `tool_call_id`).

use serde_json::{Map, Value};
use std::collections::BTreeMap;

/// Whether and how the reply may call a tool (`tool_choice`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ToolChoice {
    /// Text, optionally followed by one call (the default when tools are given).
    Auto,
    /// Text only.
    None,
    /// One call, of any tool.
    Required,
    /// One call of this tool.
    Named(String),
}

/// What the text of a reply must be (`response_format`).
#[derive(Debug, Clone, PartialEq)]
pub enum ResponseFormat {
    /// Anything.
    Text,
    /// A JSON object.
    JsonObject,
    /// JSON valid for this schema.
    JsonSchema(Value),
}

/// A request refused before it reached the model: OpenAI's `invalid_request_error`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadRequest {
    /// What is wrong, naming the field.
    pub message: String,
    /// The field (`messages[2].content`).
    pub param: Option<String>,
    /// A machine-readable code where OpenAI has one (`context_length_exceeded`).
    pub code: Option<&'static str>,
}

impl BadRequest {
    fn at(param: impl Into<String>, message: impl Into<String>) -> Self {
        Self { message: message.into(), param: Some(param.into()), code: None }
    }
}

/// A checked request.
#[derive(Debug)]
pub struct ChatRequest {
    /// The model it names (`default` or the served model's name).
    pub model: String,
    /// The messages, each `{"role", "content"}` with `tool_calls` / `tool_call_id` where given.
    pub messages: Vec<Value>,
    /// The tools in OpenAI's format, as given.
    pub tools: Vec<Value>,
    /// Each tool's `parameters` (an object schema), by name.
    pub parameters: BTreeMap<String, Value>,
    /// `tool_choice` (`None` without tools).
    pub tool_choice: ToolChoice,
    /// `response_format`.
    pub response_format: ResponseFormat,
    /// `max_completion_tokens` or `max_tokens`; `None`: what the context leaves.
    pub max_tokens: Option<usize>,
    /// Sampling temperature (OpenAI's default: 1; 0 is greedy).
    pub temperature: f64,
    /// Nucleus mass (`None`: 1).
    pub top_p: Option<f64>,
    /// Sampling seed (`None`: 0, so a request without one is still reproducible).
    pub seed: u64,
    /// Texts that end the reply (not included in it), at most 4.
    pub stop: Vec<String>,
    /// Answer as server-sent events.
    pub stream: bool,
    /// With `stream`: a last chunk with the usage (`stream_options.include_usage`).
    pub include_usage: bool,
}

/// Fields accepted and honoured.
const KNOWN: &[&str] = &[
    "model",
    "messages",
    "tools",
    "tool_choice",
    "response_format",
    "max_tokens",
    "max_completion_tokens",
    "temperature",
    "top_p",
    "seed",
    "stop",
    "stream",
    "stream_options",
    "user",
    "store",
    "metadata",
    "n",
    "logprobs",
    "top_logprobs",
    "parallel_tool_calls",
    "frequency_penalty",
    "presence_penalty",
    "logit_bias",
];

/// Parse and check a request body.
pub fn parse(body: &Value) -> Result<ChatRequest, BadRequest> {
    let Some(fields) = body.as_object() else {
        return Err(BadRequest { message: "the body must be a JSON object".into(), param: None, code: None });
    };
    if let Some(unknown) = fields.keys().find(|k| !KNOWN.contains(&k.as_str())) {
        let hint = match unknown.as_str() {
            "functions" | "function_call" => " (the legacy function fields: use tools and tool_choice)",
            _ => "",
        };
        return Err(BadRequest::at(
            unknown.clone(),
            format!("unrecognized request argument supplied: {unknown}{hint}"),
        ));
    }
    refuse_unsupported(fields)?;
    let model = match fields.get("model") {
        Some(Value::String(m)) if !m.is_empty() => m.clone(),
        _ => return Err(BadRequest::at("model", "model: required, a string (GET /v1/models lists it)")),
    };
    let messages = messages(fields.get("messages"))?;
    let (tools, parameters) = tools(fields.get("tools"))?;
    let tool_choice = tool_choice(fields.get("tool_choice"), &parameters)?;
    let response_format = response_format(fields.get("response_format"))?;
    if response_format != ResponseFormat::Text && !tools.is_empty() && tool_choice != ToolChoice::None {
        return Err(BadRequest::at(
            "response_format",
            "response_format with tools is not supported: the grammar is either the tools' or the format's \
             (send tool_choice \"none\" to answer in the format)",
        ));
    }
    let max_tokens = match (fields.get("max_completion_tokens"), fields.get("max_tokens")) {
        (Some(v), _) | (None, Some(v)) if !v.is_null() => Some(count(v, "max_tokens", 1, 1 << 20)?),
        _ => None,
    };
    let temperature = number(fields.get("temperature"), "temperature", 0.0, 2.0)?.unwrap_or(1.0);
    let top_p = number(fields.get("top_p"), "top_p", 0.0, 1.0)?.filter(|&p| p < 1.0);
    if top_p == Some(0.0) {
        return Err(BadRequest::at("top_p", "top_p must be above 0"));
    }
    let seed = match fields.get("seed") {
        None | Some(Value::Null) => 0,
        Some(v) => v.as_u64().ok_or_else(|| BadRequest::at("seed", "seed: a non-negative integer"))?,
    };
    let stop = match fields.get("stop") {
        None | Some(Value::Null) => Vec::new(),
        Some(Value::String(s)) => vec![s.clone()],
        Some(Value::Array(list)) if list.len() <= 4 => list
            .iter()
            .map(|s| s.as_str().map(str::to_string).ok_or_else(|| BadRequest::at("stop", "stop: strings only")))
            .collect::<Result<_, _>>()?,
        Some(_) => return Err(BadRequest::at("stop", "stop: a string or a list of at most 4 strings")),
    };
    if stop.iter().any(String::is_empty) {
        return Err(BadRequest::at("stop", "stop: an empty string would end every reply at once"));
    }
    let stream = flag(fields.get("stream"), "stream")?;
    let include_usage = match fields.get("stream_options") {
        None | Some(Value::Null) => false,
        Some(Value::Object(o)) => flag(o.get("include_usage"), "stream_options.include_usage")?,
        Some(_) => return Err(BadRequest::at("stream_options", "stream_options: an object")),
    };
    Ok(ChatRequest {
        model,
        messages,
        tools,
        parameters,
        tool_choice,
        response_format,
        max_tokens,
        temperature,
        top_p,
        seed,
        stop,
        stream,
        include_usage,
    })
}

/// Fields we know but cannot honour, when set to something other than their default.
fn refuse_unsupported(fields: &Map<String, Value>) -> Result<(), BadRequest> {
    let set =
        |name: &str, default: &dyn Fn(&Value) -> bool| fields.get(name).is_some_and(|v| !v.is_null() && !default(v));
    let refusals = [
        ("n", set("n", &|v| v.as_u64() == Some(1)), "n > 1: one choice per request"),
        ("logprobs", set("logprobs", &|v| v == &Value::Bool(false)), "logprobs are not returned"),
        ("top_logprobs", set("top_logprobs", &|v| v.as_u64() == Some(0)), "logprobs are not returned"),
        (
            "parallel_tool_calls",
            set("parallel_tool_calls", &|v| v == &Value::Bool(false)),
            "parallel_tool_calls: true is not supported: a reply makes at most one call \
             (send parallel_tool_calls: false)",
        ),
        ("frequency_penalty", set("frequency_penalty", &|v| v.as_f64() == Some(0.0)), "penalties are not supported"),
        ("presence_penalty", set("presence_penalty", &|v| v.as_f64() == Some(0.0)), "penalties are not supported"),
        ("logit_bias", set("logit_bias", &|v| v.as_object().is_some_and(Map::is_empty)), "logit_bias is not supported"),
    ];
    for (name, refused, why) in refusals {
        if refused {
            return Err(BadRequest::at(name, format!("{name}: {why}")));
        }
    }
    Ok(())
}

fn messages(value: Option<&Value>) -> Result<Vec<Value>, BadRequest> {
    let list = match value {
        Some(Value::Array(list)) if !list.is_empty() => list,
        _ => return Err(BadRequest::at("messages", "messages: required, a non-empty list")),
    };
    list.iter().enumerate().map(|(i, m)| message(m, &format!("messages[{i}]"))).collect()
}

fn message(value: &Value, at: &str) -> Result<Value, BadRequest> {
    let Some(fields) = value.as_object() else { return Err(BadRequest::at(at, format!("{at}: an object"))) };
    let role = match fields.get("role").and_then(Value::as_str) {
        // OpenAI's newer name for the system role.
        Some("developer") => "system",
        Some(role @ ("system" | "user" | "assistant" | "tool")) => role,
        other => {
            return Err(BadRequest::at(
                format!("{at}.role"),
                format!("{at}.role: {other:?} is not system, developer, user, assistant or tool"),
            ));
        }
    };
    let content = match fields.get("content") {
        None | Some(Value::Null) if role == "assistant" => String::new(),
        Some(Value::String(text)) => text.clone(),
        Some(Value::Array(parts)) => {
            let mut text = String::new();
            for (j, part) in parts.iter().enumerate() {
                match (part["type"].as_str(), part["text"].as_str()) {
                    (Some("text"), Some(t)) => text.push_str(t),
                    _ => {
                        return Err(BadRequest::at(
                            format!("{at}.content[{j}]"),
                            format!("{at}.content[{j}]: only text parts ({{\"type\": \"text\", \"text\": ...}})"),
                        ));
                    }
                }
            }
            text
        }
        _ => return Err(BadRequest::at(format!("{at}.content"), format!("{at}.content: a string or text parts"))),
    };
    let mut out = serde_json::json!({"role": role, "content": content});
    if let Some(calls) = fields.get("tool_calls").filter(|v| !v.is_null()) {
        let Some(list) = calls.as_array().filter(|_| role == "assistant") else {
            return Err(BadRequest::at(
                format!("{at}.tool_calls"),
                format!("{at}.tool_calls: a list, on assistant messages"),
            ));
        };
        for (j, call) in list.iter().enumerate() {
            let name = call["function"]["name"].as_str();
            let arguments = call["function"]["arguments"].as_str();
            if name.is_none() || arguments.is_none_or(|a| serde_json::from_str::<Value>(a).is_err()) {
                return Err(BadRequest::at(
                    format!("{at}.tool_calls[{j}]"),
                    format!("{at}.tool_calls[{j}]: needs function.name and function.arguments (a JSON text)"),
                ));
            }
        }
        out["tool_calls"] = calls.clone();
    }
    if role == "tool" {
        match fields.get("tool_call_id") {
            Some(Value::String(id)) => out["tool_call_id"] = Value::String(id.clone()),
            _ => {
                return Err(BadRequest::at(
                    format!("{at}.tool_call_id"),
                    format!("{at}.tool_call_id: required on a tool message"),
                ));
            }
        }
    }
    if let Some(Value::String(name)) = fields.get("name") {
        out["name"] = Value::String(name.clone());
    }
    Ok(out)
}

type Tools = (Vec<Value>, BTreeMap<String, Value>);

fn tools(value: Option<&Value>) -> Result<Tools, BadRequest> {
    let list = match value {
        None | Some(Value::Null) => return Ok(Default::default()),
        Some(Value::Array(list)) => list,
        Some(_) => return Err(BadRequest::at("tools", "tools: a list")),
    };
    let mut parameters = BTreeMap::new();
    for (i, tool) in list.iter().enumerate() {
        let at = format!("tools[{i}]");
        if tool["type"] != "function" {
            return Err(BadRequest::at(format!("{at}.type"), format!("{at}.type: only \"function\" tools")));
        }
        let function = &tool["function"];
        let name = function["name"].as_str().unwrap_or_default();
        let valid =
            (1..=64).contains(&name.len()) && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !valid {
            return Err(BadRequest::at(
                format!("{at}.function.name"),
                format!("{at}.function.name: 1 to 64 letters, digits, '_' or '-'"),
            ));
        }
        let schema = match &function["parameters"] {
            Value::Null => serde_json::json!({"type": "object", "properties": {}}),
            schema @ Value::Object(_) => schema.clone(),
            _ => {
                return Err(BadRequest::at(
                    format!("{at}.function.parameters"),
                    format!("{at}.function.parameters: a JSON Schema object"),
                ));
            }
        };
        if let Err(e) = crate::schema::compile(&schema) {
            return Err(BadRequest::at(
                format!("{at}.function.parameters"),
                format!("{at}.function.parameters: not a valid JSON Schema: {e}"),
            ));
        }
        if parameters.insert(name.to_string(), schema).is_some() {
            return Err(BadRequest::at(format!("{at}.function.name"), format!("{at}: a second tool named '{name}'")));
        }
    }
    Ok((list.clone(), parameters))
}

fn tool_choice(value: Option<&Value>, tools: &BTreeMap<String, Value>) -> Result<ToolChoice, BadRequest> {
    let choice = match value {
        None | Some(Value::Null) => return Ok(if tools.is_empty() { ToolChoice::None } else { ToolChoice::Auto }),
        Some(Value::String(s)) if s == "auto" => ToolChoice::Auto,
        Some(Value::String(s)) if s == "none" => ToolChoice::None,
        Some(Value::String(s)) if s == "required" => ToolChoice::Required,
        Some(Value::Object(o)) if o.get("type").and_then(Value::as_str) == Some("function") => {
            match o.get("function").and_then(|f| f["name"].as_str()) {
                Some(name) if tools.contains_key(name) => ToolChoice::Named(name.to_string()),
                Some(name) => {
                    return Err(BadRequest::at("tool_choice", format!("tool_choice: no tool named '{name}' in tools")));
                }
                None => {
                    return Err(BadRequest::at(
                        "tool_choice",
                        "tool_choice: {\"type\": \"function\", \"function\": {\"name\": N}}",
                    ));
                }
            }
        }
        Some(other) => {
            return Err(BadRequest::at(
                "tool_choice",
                format!("tool_choice: {other} is not \"auto\", \"none\", \"required\" or a named function"),
            ));
        }
    };
    if tools.is_empty() && matches!(choice, ToolChoice::Required | ToolChoice::Auto) {
        return Err(BadRequest::at("tool_choice", "tool_choice asks for a call but no tools were given"));
    }
    Ok(choice)
}

fn response_format(value: Option<&Value>) -> Result<ResponseFormat, BadRequest> {
    let Some(format) = value.filter(|v| !v.is_null()) else { return Ok(ResponseFormat::Text) };
    match format["type"].as_str() {
        Some("text") => Ok(ResponseFormat::Text),
        Some("json_object") => Ok(ResponseFormat::JsonObject),
        Some("json_schema") => {
            let schema = &format["json_schema"]["schema"];
            if !schema.is_object() {
                return Err(BadRequest::at(
                    "response_format.json_schema.schema",
                    "response_format.json_schema.schema: required, a JSON Schema object",
                ));
            }
            crate::schema::compile(schema).map_err(|e| {
                BadRequest::at("response_format.json_schema.schema", format!("not a valid JSON Schema: {e}"))
            })?;
            Ok(ResponseFormat::JsonSchema(schema.clone()))
        }
        _ => Err(BadRequest::at("response_format.type", "response_format.type: text, json_object or json_schema")),
    }
}

fn flag(value: Option<&Value>, name: &str) -> Result<bool, BadRequest> {
    match value {
        None | Some(Value::Null) => Ok(false),
        Some(Value::Bool(b)) => Ok(*b),
        Some(_) => Err(BadRequest::at(name, format!("{name}: true or false"))),
    }
}

fn number(value: Option<&Value>, name: &str, low: f64, high: f64) -> Result<Option<f64>, BadRequest> {
    match value {
        None | Some(Value::Null) => Ok(None),
        Some(v) => match v.as_f64() {
            Some(x) if (low..=high).contains(&x) => Ok(Some(x)),
            _ => Err(BadRequest::at(name, format!("{name}: a number from {low} to {high}"))),
        },
    }
}

fn count(value: &Value, name: &str, low: u64, high: u64) -> Result<usize, BadRequest> {
    match value.as_u64() {
        Some(n) if (low..=high).contains(&n) => Ok(n as usize),
        _ => Err(BadRequest::at(name, format!("{name}: an integer from {low} to {high}"))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn base() -> Value {
        json!({"model": "m", "messages": [{"role": "user", "content": "hi"}]})
    }

    #[test]
    fn a_plain_request_takes_openai_defaults() {
        let r = parse(&base()).unwrap();
        assert_eq!((r.temperature, r.top_p, r.seed, r.stream), (1.0, None, 0, false));
        assert_eq!(r.tool_choice, ToolChoice::None);
        assert_eq!(r.messages, vec![json!({"role": "user", "content": "hi"})]);
    }

    #[test]
    fn unsupported_and_unknown_fields_are_named() {
        for (field, value) in
            [("n", json!(2)), ("logprobs", json!(true)), ("parallel_tool_calls", json!(true)), ("frobnicate", json!(1))]
        {
            let mut body = base();
            body[field] = value;
            let e = parse(&body).unwrap_err();
            assert_eq!(e.param.as_deref(), Some(field), "{e:?}");
            assert!(e.message.contains(field), "{e:?}");
        }
        let mut body = base();
        body["n"] = json!(1);
        body["parallel_tool_calls"] = json!(false);
        assert!(parse(&body).is_ok(), "defaults are accepted");
    }

    #[test]
    fn tools_must_have_valid_schemas_and_a_named_choice_must_exist() {
        let mut body = base();
        body["tools"] = json!([{"type": "function", "function": {"name": "f", "parameters": {"type": 7}}}]);
        assert_eq!(parse(&body).unwrap_err().param.as_deref(), Some("tools[0].function.parameters"));
        body["tools"] = json!([{"type": "function", "function": {"name": "f"}}]);
        assert_eq!(parse(&body).unwrap().tool_choice, ToolChoice::Auto);
        body["tool_choice"] = json!({"type": "function", "function": {"name": "g"}});
        assert!(parse(&body).unwrap_err().message.contains("no tool named 'g'"));
    }

    #[test]
    fn messages_take_text_parts_tool_calls_and_tool_results() {
        let mut body = base();
        body["messages"] = json!([
            {"role": "developer", "content": [{"type": "text", "text": "be "}, {"type": "text", "text": "brief"}]},
            {"role": "assistant", "content": null, "tool_calls": [
                {"id": "c1", "type": "function", "function": {"name": "f", "arguments": "{\"a\": 1}"}}]},
            {"role": "tool", "tool_call_id": "c1", "content": "42"},
        ]);
        let r = parse(&body).unwrap();
        assert_eq!(r.messages[0], json!({"role": "system", "content": "be brief"}));
        assert_eq!(r.messages[1]["content"], "");
        assert_eq!(r.messages[2]["tool_call_id"], "c1");
        body["messages"][2] = json!({"role": "tool", "content": "42"});
        assert_eq!(parse(&body).unwrap_err().param.as_deref(), Some("messages[2].tool_call_id"));
        body["messages"] = json!([{"role": "user", "content": [{"type": "image_url", "image_url": {}}]}]);
        assert_eq!(parse(&body).unwrap_err().param.as_deref(), Some("messages[0].content[0]"));
    }
}
