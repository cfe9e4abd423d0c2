//! `openai:URL[#model]`: any OpenAI-compatible chat-completions endpoint (llama.cpp server,
//! vLLM, Ollama, a hosted GPT-4). Streams by default (server-sent events), sends the skills
//! as `tools`, times out, retries transient failures, and reads the API key from
//! `LIGHTPLANNER_API_KEY` (else `OPENAI_API_KEY`). A tool call in the answer is turned into
//! our `[action]` text, so one parser serves every model. Plain `http://` is built in; build
//! with `--features tls` for `https://` endpoints.

use super::{Model, ModelError, Reply, Request};
use serde_json::{Value, json};
use std::io::{BufRead, BufReader, Read};
use std::time::{Duration, Instant};

/// How the endpoint is used.
#[derive(Debug, Clone)]
pub struct OpenAiOptions {
    /// Stream the answer (server-sent events).
    pub stream: bool,
    /// The whole request's deadline.
    pub timeout: Duration,
    /// Extra tries after a connection error, a timeout, a 429 or a 5xx.
    pub retries: u32,
    /// Sampling temperature (0: greedy).
    pub temperature: f64,
    /// Sampling seed, sent for servers that honour it.
    pub seed: u64,
    /// Nucleus sampling mass (with a temperature).
    pub top_p: Option<f64>,
    /// Longest answer in tokens.
    pub max_tokens: u32,
}

impl Default for OpenAiOptions {
    fn default() -> Self {
        Self {
            stream: true,
            timeout: Duration::from_secs(120),
            retries: 2,
            temperature: 0.0,
            seed: 0,
            top_p: None,
            max_tokens: 512,
        }
    }
}

/// A chat-completions endpoint.
pub struct OpenAiModel {
    url: String,
    model: Option<String>,
    key: Option<String>,
    options: OpenAiOptions,
    agent: ureq::Agent,
}

impl OpenAiModel {
    /// `url` is the API base (`http://host:port/v1`) or the full `/chat/completions` URL.
    pub fn new(url: &str, model: Option<String>, options: OpenAiOptions) -> Self {
        let endpoint =
            if url.ends_with("/chat/completions") { url.to_string() } else { format!("{url}/chat/completions") };
        let key = std::env::var("LIGHTPLANNER_API_KEY").or_else(|_| std::env::var("OPENAI_API_KEY")).ok();
        let agent = ureq::Agent::config_builder()
            .timeout_global(Some(options.timeout))
            .http_status_as_error(false)
            .build()
            .into();
        Self { url: endpoint, model, key, options, agent }
    }

    fn body(&self, request: &Request<'_>) -> Value {
        let mut body = json!({
            "model": self.model.clone().unwrap_or_else(|| "default".into()),
            "messages": request.messages,
            "tools": request.tools,
            "stream": self.options.stream,
            "temperature": self.options.temperature,
            "seed": self.options.seed,
            "max_tokens": self.options.max_tokens,
            "stop": STOPS,
        });
        let fields = body.as_object_mut().expect("an object");
        if request.tools.is_empty() {
            fields.remove("tools");
        }
        if self.options.stream {
            // The token count of a streamed answer comes in a last chunk, when asked for.
            fields.insert("stream_options".into(), json!({"include_usage": true}));
        }
        if let Some(p) = self.options.top_p {
            fields.insert("top_p".into(), json!(p));
        }
        body
    }

    /// One request with a body of the caller's making, no retries: the answer's pieces as they
    /// came (for `bench tool-calls`, which scores an endpoint's calls as it sent them).
    pub fn send(&self, body: &Value, on_token: &mut dyn FnMut(&str)) -> Result<Answer, String> {
        let streamed = body["stream"].as_bool().unwrap_or(false);
        self.exchange(&body.to_string(), streamed, on_token).map_err(|(Attempt::Retry(why) | Attempt::Fatal(why))| why)
    }

    fn once(&self, body: &str, on_token: &mut dyn FnMut(&str)) -> Result<Reply, Attempt> {
        let started = Instant::now();
        let answer = self.exchange(body, self.options.stream, on_token)?;
        let tokens = answer.tokens;
        let text = answer.into_text(on_token);
        Ok(Reply { text, tokens, decode_ms: started.elapsed().as_secs_f64() * 1e3, ..Default::default() })
    }

    fn exchange(&self, body: &str, streamed: bool, on_token: &mut dyn FnMut(&str)) -> Result<Answer, Attempt> {
        let mut call = self.agent.post(&self.url).header("Content-Type", "application/json");
        if let Some(key) = &self.key {
            call = call.header("Authorization", &format!("Bearer {key}"));
        }
        let mut response = call.send(body).map_err(|e| Attempt::Retry(format!("{}: {e}", self.url)))?;
        let status = response.status().as_u16();
        if status != 200 {
            let mut text = String::new();
            let _ = response.body_mut().as_reader().take(2000).read_to_string(&mut text);
            let why = format!("{} answered HTTP {status}: {}", self.url, text.trim());
            return Err(if status == 429 || status >= 500 { Attempt::Retry(why) } else { Attempt::Fatal(why) });
        }
        let reader = response.body_mut().as_reader();
        let mut answer = Answer::default();
        let too_long = || Attempt::Fatal(format!("{}: the answer is longer than {MAX_ANSWER_BYTES} bytes", self.url));
        let reader = reader.take(MAX_ANSWER_BYTES + 1);
        if streamed {
            let mut read = 0u64;
            for line in BufReader::new(reader).lines() {
                let line = line.map_err(|e| Attempt::Retry(format!("{}: reading the stream: {e}", self.url)))?;
                read += line.len() as u64 + 1;
                if read > MAX_ANSWER_BYTES {
                    return Err(too_long());
                }
                let Some(data) = line.strip_prefix("data:").map(str::trim) else { continue };
                if data == "[DONE]" {
                    break;
                }
                let chunk: Value = serde_json::from_str(data)
                    .map_err(|e| Attempt::Fatal(format!("{}: a stream chunk is not JSON ({e}): {data}", self.url)))?;
                if chunk["error"].is_object() {
                    return Err(Attempt::Fatal(format!("{}: the stream ended in an error: {data}", self.url)));
                }
                answer.absorb(&chunk["choices"][0]["delta"], on_token);
                answer.finish(&chunk);
            }
        } else {
            let mut text = String::new();
            BufReader::new(reader)
                .read_to_string(&mut text)
                .map_err(|e| Attempt::Retry(format!("{}: reading the answer: {e}", self.url)))?;
            if text.len() as u64 > MAX_ANSWER_BYTES {
                return Err(too_long());
            }
            let value: Value = serde_json::from_str(&text)
                .map_err(|e| Attempt::Fatal(format!("{}: the answer is not JSON ({e})", self.url)))?;
            let message = &value["choices"][0]["message"];
            if message.is_null() {
                return Err(Attempt::Fatal(format!("{}: the answer has no choices[0].message: {text}", self.url)));
            }
            answer.absorb(message, on_token);
            answer.finish(&value);
        }
        Ok(answer)
    }
}

/// Where a step's reply ends: the texts a local model stops at (`GenerateOptions::default`),
/// sent as `stop` so an endpoint ends where a local run would. OpenAI's API leaves the stop text
/// out of the answer; [`Answer::into_text`] closes the block it ended.
const STOPS: [&str; 3] = ["[/action]", "</tool_call>", "<|im_end|>"];

/// Largest answer read from an endpoint (bytes): a step's reply is a few hundred; what a
/// runaway endpoint sends past this is not read, and the reply is not kept (row 23 of
/// docs/reliability.md).
const MAX_ANSWER_BYTES: u64 = 1 << 20;

enum Attempt {
    Retry(String),
    Fatal(String),
}

/// The pieces of an answer: content text and tool calls (streamed in fragments).
#[derive(Debug, Default)]
pub struct Answer {
    /// The text.
    pub content: String,
    /// Each call's name and arguments text, in order.
    pub calls: Vec<(String, String)>,
    /// Tokens generated, when the endpoint says (`usage`).
    pub tokens: Option<usize>,
    /// Prompt tokens taken from the endpoint's cache, when it says
    /// (`usage.prompt_tokens_details.cached_tokens`).
    pub cached_tokens: Option<usize>,
    /// `finish_reason`.
    pub finish_reason: Option<String>,
    /// When the first piece of text or of a call arrived.
    pub first_piece: Option<Instant>,
}

impl Answer {
    fn absorb(&mut self, delta: &Value, on_token: &mut dyn FnMut(&str)) {
        let has_call = delta["tool_calls"].as_array().is_some_and(|c| !c.is_empty());
        if self.first_piece.is_none() && (delta["content"].as_str().is_some_and(|t| !t.is_empty()) || has_call) {
            self.first_piece = Some(Instant::now());
        }
        if let Some(text) = delta["content"].as_str() {
            on_token(text);
            self.content.push_str(text);
        }
        for (i, call) in delta["tool_calls"].as_array().into_iter().flatten().enumerate() {
            let index = call["index"].as_u64().map_or(i, |n| n as usize);
            while self.calls.len() <= index {
                self.calls.push(Default::default());
            }
            let slot = &mut self.calls[index];
            slot.0.push_str(call["function"]["name"].as_str().unwrap_or(""));
            slot.1.push_str(call["function"]["arguments"].as_str().unwrap_or(""));
        }
    }

    /// The finish reason and usage of a whole answer or of a stream's chunk that has them.
    fn finish(&mut self, value: &Value) {
        if let Some(reason) = value["choices"][0]["finish_reason"].as_str() {
            self.finish_reason = Some(reason.to_string());
        }
        let usage = &value["usage"];
        if let Some(n) = usage["completion_tokens"].as_u64() {
            self.tokens = Some(n as usize);
        }
        if let Some(n) = usage["prompt_tokens_details"]["cached_tokens"].as_u64() {
            self.cached_tokens = Some(n as usize);
        }
    }

    /// Content, then each tool call written as an `[action]` block (parsed like any reply).
    fn into_text(self, on_token: &mut dyn FnMut(&str)) -> String {
        let mut text = self.content;
        // Cut by the token budget ("length"), the block was not ended by a stop text: a local
        // run's reply stays open there too, and the parser says so.
        if self.finish_reason.as_deref() != Some("length")
            && let Some(close) = unclosed(&text)
        {
            on_token(close);
            text.push_str(close);
        }
        for (name, arguments) in self.calls {
            // The arguments as the endpoint wrote them (the layout a local run's reply has),
            // unless they are not JSON: then as a string, which the validator refuses.
            let arguments = match serde_json::from_str::<Value>(&arguments) {
                Ok(_) => arguments,
                Err(_) => Value::String(arguments).to_string(),
            };
            let block = format!("\n[action]{{\"name\": {}, \"arguments\": {arguments}}}[/action]", Value::String(name));
            on_token(&block);
            text.push_str(&block);
        }
        text
    }
}

/// The closing tag a reply cut at a stop text lacks: an `[action]` or `<tool_call>` block
/// opened and not closed (the endpoint removed the stop text that closed it).
fn unclosed(text: &str) -> Option<&'static str> {
    [("[action]", "[/action]"), ("<tool_call>", "</tool_call>")].into_iter().find_map(|(open, close)| {
        let opened = text.rfind(open)?;
        (!text[opened..].contains(close)).then_some(close)
    })
}

impl Model for OpenAiModel {
    fn spec(&self) -> String {
        match &self.model {
            Some(m) => format!("openai:{}#{m}", self.url),
            None => format!("openai:{}", self.url),
        }
    }

    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        let body = self.body(request).to_string();
        let mut last = String::new();
        for attempt in 0..=self.options.retries {
            if attempt > 0 {
                tracing::warn!(attempt, error = %last, "retrying the model request");
                std::thread::sleep(Duration::from_millis(250 << attempt.min(4)));
            }
            match self.once(&body, on_token) {
                Ok(reply) => return Ok(reply),
                Err(Attempt::Fatal(why)) => return Err(ModelError::Failed(why)),
                Err(Attempt::Retry(why)) => last = why,
            }
        }
        Err(ModelError::Failed(format!("{last} (after {} tries)", self.options.retries + 1)))
    }
}
