//! Chat messages and chat templates: the chat rendered through the model's own template with
//! minijinja (tools included), with a built-in ChatML template in Qwen2.5's tool style as the
//! fallback. Every model sees its prompt through this, local or remote.

use minijinja::{Environment, context};
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// One chat message.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Message {
    /// `system`, `user` or `assistant`.
    pub role: String,
    /// The text.
    pub content: String,
}

impl Message {
    /// A message with `role`.
    pub fn new(role: &str, content: impl Into<String>) -> Self {
        Self { role: role.to_string(), content: content.into() }
    }
}

/// The built-in ChatML template, with tools in Qwen2.5's `<tools>` style.
pub const CHATML: &str = r#"{%- if tools %}<|im_start|>system
{% if messages[0].role == "system" %}{{ messages[0].content }}{% else %}You are a helpful assistant.{% endif %}

# Tools

You are provided with function signatures within <tools></tools> XML tags:
<tools>
{%- for tool in tools %}
{{ tool | tojson }}
{%- endfor %}
</tools><|im_end|>
{% elif messages[0].role == "system" %}<|im_start|>system
{{ messages[0].content }}<|im_end|>
{% endif -%}
{%- for message in messages %}{% if message.role != "system" %}<|im_start|>{{ message.role }}
{{ message.content }}<|im_end|>
{% endif %}{% endfor -%}
{%- if add_generation_prompt %}<|im_start|>assistant
{% endif -%}"#;

/// Why a chat template could not be used.
#[derive(Debug, thiserror::Error)]
#[error("chat template: {0}")]
pub struct TemplateError(String);

/// A chat template, compiled once per run (cloned per episode by `eval`).
#[derive(Clone)]
pub struct ChatTemplate {
    env: Environment<'static>,
    /// Whether the template places the tools itself; if not, they go into the system message.
    uses_tools: bool,
    /// Whether it renders assistant messages' `tool_calls`; if not, each call is written into
    /// the message's text.
    renders_calls: bool,
    /// Where it came from (`built-in ChatML`, `GGUF metadata`, a file).
    pub origin: String,
}

/// Qwen2.5's official template writes its tool-call example as `{{\"name\": ...}}` inside a
/// string literal, where Jinja does not unescape it: every Qwen2.5 prompt with tools shows the
/// model doubled braces, and the 1.5B model imitates them (`{{"name": "pick", ...}}}}`). The
/// example is meant with single braces; restore them.
fn fix_doubled_braces(source: &str) -> String {
    source.replace(
        "{{\\\"name\\\": <function-name>, \\\"arguments\\\": <args-json-object>}}",
        "{\\\"name\\\": <function-name>, \\\"arguments\\\": <args-json-object>}",
    )
}

impl ChatTemplate {
    /// Compile a Jinja chat template (as found in GGUF metadata or `tokenizer_config.json`).
    pub fn new(source: &str, origin: &str) -> Result<Self, TemplateError> {
        let mut env = Environment::new();
        env.set_unknown_method_callback(minijinja_contrib::pycompat::unknown_method_callback);
        env.add_function("raise_exception", |msg: String| -> Result<String, minijinja::Error> {
            Err(minijinja::Error::new(minijinja::ErrorKind::InvalidOperation, msg))
        });
        let source = fix_doubled_braces(source);
        env.add_template_owned("chat", source.clone()).map_err(|e| TemplateError(e.to_string()))?;
        Ok(Self {
            env,
            uses_tools: source.contains("tools"),
            renders_calls: source.contains("tool_calls"),
            origin: origin.to_string(),
        })
    }

    /// A template from a file: a `tokenizer_config.json` (its `chat_template`, a string or the
    /// `tool_use`/`default` entry of a list) or a Jinja file.
    pub fn from_file(path: &std::path::Path) -> Result<Self, TemplateError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| TemplateError(format!("{name}: {e}")))?;
        if !name.ends_with(".json") {
            return Self::new(&text, &name);
        }
        let config: Value = serde_json::from_str(&text).map_err(|e| TemplateError(format!("{name}: not JSON: {e}")))?;
        let source = match &config["chat_template"] {
            Value::String(s) => s.clone(),
            Value::Array(list) => ["tool_use", "default"]
                .iter()
                .find_map(|want| {
                    list.iter().find(|t| t["name"] == *want).and_then(|t| t["template"].as_str()).map(str::to_string)
                })
                .ok_or_else(|| TemplateError(format!("{name}: chat_template: no 'tool_use' or 'default' entry")))?,
            _ => return Err(TemplateError(format!("{name}: chat_template: missing (expected a string)"))),
        };
        Self::new(&source, &name)
    }

    /// A GGUF's own template (its `tokenizer.chat_template`), else the built-in ChatML: what
    /// inference and fine-tuning both render a local model's prompts with.
    pub fn from_gguf(source: Option<&str>) -> Result<Self, TemplateError> {
        match source {
            Some(source) => Self::new(source, "GGUF metadata"),
            None => Ok(Self::chatml()),
        }
    }

    /// The built-in ChatML template.
    pub fn chatml() -> Self {
        Self::new(CHATML, "built-in ChatML").expect("the built-in template compiles")
    }

    /// Render `messages` with `tools`, ending with the assistant's generation prompt.
    pub fn render(&self, messages: &[Message], tools: &[Value]) -> Result<String, TemplateError> {
        let messages: Vec<Value> =
            messages.iter().map(|m| serde_json::json!({"role": m.role, "content": m.content})).collect();
        self.render_json(&messages, tools)
    }

    /// Render chat messages as OpenAI's API writes them (`tool` messages, assistant messages
    /// with `tool_calls`) with `tools`, ending with the assistant's generation prompt: what
    /// `serve-llm` renders a request with, and through [`ChatTemplate::render`] the planner too,
    /// so both give a model the same tokens. A call's `arguments` (a JSON string in the API) is
    /// given to the template as the object it holds, as Hugging Face templates expect; a
    /// template without tool support sees the tools in the system message, and one that does
    /// not render `tool_calls` (the built-in ChatML too) each call as a `<tool_call>` block of
    /// the assistant's text.
    pub fn render_json(&self, messages: &[Value], tools: &[Value]) -> Result<String, TemplateError> {
        let template = self.env.get_template("chat").map_err(|e| TemplateError(e.to_string()))?;
        let mut messages: Vec<Value> = messages.iter().map(|m| self.for_template(m)).collect();
        if !self.uses_tools && !tools.is_empty() {
            // A template without tool support (SmolLM2's): list them in the system message.
            let listing: Vec<String> = tools.iter().map(|t| t.to_string()).collect();
            let section = format!("\n\n# Tools\n\n<tools>\n{}\n</tools>", listing.join("\n"));
            match messages.first_mut().filter(|m| m["role"] == "system") {
                Some(system) => {
                    let content = format!("{}{section}", system["content"].as_str().unwrap_or_default());
                    system["content"] = Value::String(content);
                }
                None => messages.insert(0, serde_json::json!({"role": "system", "content": section.trim_start()})),
            }
        }
        template
            .render(context! {
                messages => messages,
                tools => tools,
                add_generation_prompt => true,
                bos_token => "",
                eos_token => "<|im_end|>",
            })
            .map_err(|e| TemplateError(format!("{e:#}")))
    }

    /// One message as the template reads it (see [`ChatTemplate::render_json`]).
    fn for_template(&self, message: &Value) -> Value {
        let mut message = message.clone();
        let Some(calls) = message.get_mut("tool_calls").and_then(Value::as_array_mut) else { return message };
        for call in calls.iter_mut() {
            let function = &mut call["function"];
            if let Some(text) = function["arguments"].as_str()
                && let Ok(parsed) = serde_json::from_str::<Value>(text)
            {
                function["arguments"] = parsed;
            }
        }
        if !self.renders_calls {
            let blocks: Vec<String> = calls
                .iter()
                .map(|c| {
                    let call =
                        serde_json::json!({"name": c["function"]["name"], "arguments": c["function"]["arguments"]});
                    format!("<tool_call>\n{call}\n</tool_call>")
                })
                .collect();
            let text = message["content"].as_str().unwrap_or_default().to_string();
            let joined = [text.trim_end().to_string(), blocks.join("\n")].join("\n");
            message["content"] = Value::String(joined.trim_start().to_string());
        }
        message
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn chatml_carries_system_tools_and_turns() {
        let t = ChatTemplate::chatml();
        let tools = vec![json!({"type": "function", "function": {"name": "pick"}})];
        let text = t.render(&[Message::new("system", "SYS"), Message::new("user", "Task goal: x")], &tools).unwrap();
        assert!(text.starts_with("<|im_start|>system\nSYS\n\n# Tools"), "{text}");
        assert!(text.contains("{\"function\":{\"name\":\"pick\"},\"type\":\"function\"}") || text.contains("\"pick\""));
        assert!(text.contains("<|im_start|>user\nTask goal: x<|im_end|>\n"));
        assert!(text.ends_with("<|im_start|>assistant\n"), "{text}");
    }

    #[test]
    fn a_call_in_the_history_is_written_where_the_template_does_not_render_calls() {
        let messages = vec![
            json!({"role": "user", "content": "pick it"}),
            json!({"role": "assistant", "content": "", "tool_calls": [
                {"id": "c1", "type": "function", "function": {"name": "pick", "arguments": "{\"box\": [1, 2, 3, 4]}"}}]}),
            json!({"role": "tool", "tool_call_id": "c1", "content": "ok"}),
        ];
        let tools = vec![json!({"type": "function", "function": {"name": "pick"}})];
        let text = ChatTemplate::chatml().render_json(&messages, &tools).unwrap();
        let call =
            "<|im_start|>assistant\n<tool_call>\n{\"name\":\"pick\",\"arguments\":{\"box\":[1,2,3,4]}}\n</tool_call>";
        assert!(text.contains(call), "{text}");
        assert!(text.contains("<|im_start|>tool\nok<|im_end|>"), "{text}");
    }

    #[test]
    fn a_template_using_python_methods_renders() {
        let src = "{% for m in messages %}{{ m.role.upper() }}:{{ m.content.strip() }}|{% endfor %}";
        let t = ChatTemplate::new(src, "test").unwrap();
        assert_eq!(t.render(&[Message::new("user", " hi ")], &[]).unwrap(), "USER:hi|");
    }

    #[test]
    fn a_broken_template_is_an_error() {
        assert!(ChatTemplate::new("{% for %}", "test").is_err());
    }

    #[test]
    fn qwen_templates_show_the_tool_call_example_with_single_braces() {
        // The line as Qwen2.5's GGUF / tokenizer_config.json template has it.
        let src = r#"{%- if tools %}{{- "<tool_call>\n{{\"name\": <function-name>, \"arguments\": <args-json-object>}}\n</tool_call>" }}{%- endif %}"#;
        let tools = vec![json!({"type": "function", "function": {"name": "pick"}})];
        let text = ChatTemplate::new(src, "test").unwrap().render(&[Message::new("user", "x")], &tools).unwrap();
        assert_eq!(text, "<tool_call>\n{\"name\": <function-name>, \"arguments\": <args-json-object>}\n</tool_call>");
    }
}
