//! `lightplanner serve-llm`: a local model behind OpenAI's chat-completions API, so the
//! official clients and every agent framework can use it, with tool calls that always parse and
//! match their schemas: a request with tools is decoded under a grammar built from those tools
//! ([`grammar`]), and the call is checked against its schema once more before it is sent.
//!
//! One worker thread owns the model (a CPU runs one reply at a time); requests wait in a small
//! bounded queue (a full queue answers 429). The model's KV cache is kept across requests, so a
//! request that shares its system prompt and tools with the previous one prefills only what
//! differs, and `--prefix-cache` keeps long prefixes on disk across processes. A client that
//! goes away cancels its decoding. The HTTP side is [`http`].

pub mod grammar;
pub mod http;
pub mod reply;
pub mod request;

use crate::llm::registry::Progress;
use crate::llm::{GenerateOptions, LocalModel};
use crate::model::chat::ChatTemplate;
use crate::model::{LocalOptions, ModelError, ModelSpec};
use reply::{Delta, Ended, Finished, ReplyStream};
use request::ChatRequest;
use serde_json::{Value, json};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::{Arc, mpsc};
use tokio::sync::mpsc::UnboundedSender;

/// An error in OpenAI's shape: `{"error": {"message", "type", "param", "code"}}`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiError {
    /// The HTTP status.
    pub status: u16,
    /// `invalid_request_error`, `server_error`...
    pub kind: &'static str,
    /// What happened, for a person.
    pub message: String,
    /// The request field at fault.
    pub param: Option<String>,
    /// A machine-readable code.
    pub code: Option<&'static str>,
}

impl ApiError {
    /// A request the server will not take: 400.
    pub fn invalid(message: impl Into<String>) -> Self {
        Self { status: 400, kind: "invalid_request_error", message: message.into(), param: None, code: None }
    }

    /// The server failed: 500.
    pub fn server(message: impl Into<String>) -> Self {
        Self { status: 500, kind: "server_error", message: message.into(), param: None, code: None }
    }

    /// The body OpenAI's clients parse.
    pub fn body(&self) -> Value {
        json!({"error": {"message": self.message, "type": self.kind, "param": self.param, "code": self.code}})
    }
}

impl From<request::BadRequest> for ApiError {
    fn from(e: request::BadRequest) -> Self {
        Self { status: 400, kind: "invalid_request_error", message: e.message, param: e.param, code: e.code }
    }
}

/// Token counts of one answer, as OpenAI reports them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Usage {
    /// Tokens of the rendered prompt.
    pub prompt: usize,
    /// Of those, taken from the KV cache or the prefix store instead of computed.
    pub cached: usize,
    /// Tokens generated.
    pub completion: usize,
}

impl Usage {
    /// OpenAI's `usage` object.
    pub fn body(&self) -> Value {
        json!({
            "prompt_tokens": self.prompt,
            "completion_tokens": self.completion,
            "total_tokens": self.prompt + self.completion,
            "prompt_tokens_details": {"cached_tokens": self.cached},
        })
    }
}

/// How an answer ended, with its counts and timings.
#[derive(Debug, Clone)]
pub struct Done {
    /// The answer (its deltas already sent).
    pub answer: Finished,
    /// Token counts.
    pub usage: Usage,
    /// Milliseconds on the prompt and on generating (llama-server's `timings`, in spirit).
    pub timings: (f64, f64),
}

/// What the worker sends back about one request, in order: deltas, then one `Done` or `Failed`.
#[derive(Debug)]
pub enum Event {
    /// A piece of the answer.
    Delta(Delta),
    /// The answer is complete.
    Done(Box<Done>),
    /// The request failed (before any delta, except a server fault).
    Failed(ApiError),
}

/// A queued request.
struct Job {
    request: ChatRequest,
    /// Names the call of its answer (`call_ID`).
    id: u64,
    events: UnboundedSender<Event>,
}

/// What the HTTP side shares: the model's name and the queue to the worker.
pub struct LlmServer {
    /// The served model's name (`GET /v1/models`); requests may also name it `default`.
    pub model: String,
    /// When the model was loaded (seconds since the epoch).
    pub created: u64,
    jobs: SyncSender<Job>,
    next_id: AtomicU64,
    /// What the worker did, for `GET /health`.
    pub counts: Arc<Counts>,
}

/// Requests by how they ended, counted by the worker: what an operator (and a test) reads to
/// see that a client that went away stopped its decoding.
#[derive(Debug, Default)]
pub struct Counts {
    /// Answered in full.
    pub answered: AtomicU64,
    /// Refused by the worker (context, grammar) or failed.
    pub failed: AtomicU64,
    /// Decoding stopped because the client went away (or never decoded: gone while queued).
    pub cancelled: AtomicU64,
}

impl Counts {
    /// As JSON.
    pub fn body(&self) -> Value {
        json!({
            "answered": self.answered.load(Ordering::Relaxed),
            "failed": self.failed.load(Ordering::Relaxed),
            "cancelled": self.cancelled.load(Ordering::Relaxed),
        })
    }
}

/// Why a request was not queued.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QueueError {
    /// As many requests are waiting as the queue holds.
    Full,
    /// The worker has stopped.
    Gone,
}

impl LlmServer {
    /// Whether `name` is what a request may call the served model.
    pub fn serves(&self, name: &str) -> bool {
        name == self.model || name == "default"
    }

    /// Queue `request`; its events arrive on `events`. Returns its id.
    pub fn submit(&self, request: ChatRequest, events: UnboundedSender<Event>) -> Result<u64, QueueError> {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed) + 1;
        match self.jobs.try_send(Job { request, id, events }) {
            Ok(()) => Ok(id),
            Err(TrySendError::Full(_)) => Err(QueueError::Full),
            Err(TrySendError::Disconnected(_)) => Err(QueueError::Gone),
        }
    }
}

/// Load `spec` (a registry name or `gguf:PATH`) on a worker thread that will own it and answer
/// the queue (at most `queue` waiting); returns once the model is loaded.
pub fn start(
    spec: &ModelSpec,
    local: LocalOptions,
    chat_template: Option<PathBuf>,
    queue: usize,
    mut progress: Box<dyn Progress + Send>,
) -> Result<Arc<LlmServer>, ModelError> {
    if !matches!(spec, ModelSpec::Gguf(_) | ModelSpec::Registry(_)) {
        return Err(ModelError::Spec {
            spec: format!("{spec:?}"),
            reason: "serve-llm serves a local model: a registry name or gguf:PATH".into(),
        });
    }
    let (jobs, queued) = mpsc::sync_channel::<Job>(queue.max(1));
    let (ready, loaded) = mpsc::channel::<Result<String, ModelError>>();
    let spec = spec.clone();
    let counts = Arc::new(Counts::default());
    let worker_counts = counts.clone();
    std::thread::Builder::new()
        .name("serve-llm worker".into())
        .spawn(move || {
            let opened = crate::model::open_local(&spec, &local, progress.as_mut()).and_then(|model| {
                let template = match &chat_template {
                    Some(path) => ChatTemplate::from_file(path),
                    None => crate::model::local::template_of(&model),
                };
                template.map(|t| (model, t)).map_err(|e| ModelError::Failed(e.to_string()))
            });
            let (mut model, template) = match opened {
                Ok(pair) => pair,
                Err(e) => {
                    let _ = ready.send(Err(e));
                    return;
                }
            };
            let _ = ready.send(Ok(model.spec().to_string()));
            drop(progress);
            for job in queued {
                if job.events.is_closed() {
                    worker_counts.cancelled.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                let counter = match answer(&mut model, &template, job) {
                    Outcome::Answered => &worker_counts.answered,
                    Outcome::Failed => &worker_counts.failed,
                    Outcome::Cancelled => &worker_counts.cancelled,
                };
                counter.fetch_add(1, Ordering::Relaxed);
            }
        })
        .map_err(|e| ModelError::Failed(format!("the serve-llm worker: {e}")))?;
    let model = loaded.recv().map_err(|_| ModelError::Failed("the serve-llm worker died while loading".into()))??;
    let created = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    Ok(Arc::new(LlmServer { model, created, jobs, next_id: AtomicU64::new(0), counts }))
}

/// How the worker's part of a request ended.
enum Outcome {
    Answered,
    Failed,
    Cancelled,
}

/// Decode one request's answer, sending its events.
fn answer(model: &mut LocalModel, template: &ChatTemplate, job: Job) -> Outcome {
    let events = job.events.clone();
    let (event, outcome) = match decode(model, template, job) {
        Ok(done) => (Event::Done(Box::new(done)), Outcome::Answered),
        Err(e) => (Event::Failed(e), Outcome::Failed),
    };
    if events.send(event).is_err() { Outcome::Cancelled } else { outcome }
}

fn decode(model: &mut LocalModel, template: &ChatTemplate, job: Job) -> Result<Done, ApiError> {
    let request = &job.request;
    let rendered = template
        .render_json(&request.messages, &request.tools)
        .map_err(|e| ApiError::invalid(format!("the model's chat template refused the messages: {e}")))?;
    let prompt = model.tokenizer.encode(&rendered).map_err(|e| ApiError::server(format!("tokenizing: {e}")))?.len();
    let limit = model.context_limit();
    let too_long = |message: String| ApiError {
        status: 400,
        kind: "invalid_request_error",
        message,
        param: Some("messages".into()),
        code: Some("context_length_exceeded"),
    };
    if prompt >= limit {
        return Err(too_long(format!("the prompt is {prompt} tokens; the model's context holds {limit}")));
    }
    let max_tokens = request.max_tokens.unwrap_or(limit - prompt);
    if prompt + max_tokens > limit {
        return Err(too_long(format!(
            "the prompt ({prompt} tokens) and max_tokens ({max_tokens}) exceed the model's context of {limit} tokens"
        )));
    }
    let lark = grammar::build(request);
    if let Some(lark) = &lark {
        model.constraint(lark).map_err(|e| {
            let mut e =
                ApiError::invalid(format!("the tools' or format's schemas cannot be decoded under a grammar: {e}"));
            e.param = Some(if request.tools.is_empty() { "response_format" } else { "tools" }.into());
            e
        })?;
    }
    let saved = std::mem::replace(
        &mut model.options,
        GenerateOptions {
            max_tokens,
            temperature: request.temperature,
            top_p: request.top_p,
            seed: request.seed,
            stop: request.stop.clone(),
            ..GenerateOptions::default()
        },
    );
    let cancel = Arc::new(AtomicBool::new(false));
    model.set_cancel(Some(cancel.clone()));
    let calls = lark.is_some() && !request.parameters.is_empty() && request.tool_choice != request::ToolChoice::None;
    let mut stream = ReplyStream::new(calls, request.stop.clone(), format!("call_{}", job.id));
    let events = &job.events;
    let mut on_token = |piece: &str| {
        for delta in stream.push(piece) {
            if events.send(Event::Delta(delta)).is_err() {
                cancel.store(true, Ordering::Relaxed);
            }
        }
        if stream.stopped() || events.is_closed() {
            cancel.store(true, Ordering::Relaxed);
        }
    };
    let result = model.complete(&rendered, lark.as_deref(), &mut on_token);
    model.set_cancel(None);
    model.options = saved;
    let completion = result.map_err(|e| ApiError::server(format!("inference failed: {e}")))?;
    let ended = if completion.tokens >= max_tokens { Ended::Length } else { Ended::Stop };
    let answer = stream.finish(ended);
    check(request, &answer)?;
    for delta in answer.deltas.clone() {
        let _ = events.send(Event::Delta(delta));
    }
    let usage = Usage { prompt, cached: prompt - completion.prefilled.min(prompt), completion: completion.tokens };
    Ok(Done { answer, usage, timings: (completion.prefill_ms, completion.decode_ms) })
}

/// The grammar's promise checked once more by the validator: a call's arguments and a JSON
/// answer are valid for their schemas, or the answer is a server error, never sent as valid.
fn check(request: &ChatRequest, answer: &Finished) -> Result<(), ApiError> {
    let invalid = |what: &str, why: String| ApiError::server(format!("the decoded {what} failed validation: {why}"));
    if let Some(call) = &answer.call {
        let schema =
            request.parameters.get(&call.name).ok_or_else(|| invalid("call", format!("no tool '{}'", call.name)))?;
        let arguments: Value = serde_json::from_str(&call.arguments).map_err(|e| invalid("call", e.to_string()))?;
        let validator = crate::schema::compile(schema).map_err(|e| invalid("call", e.to_string()))?;
        if let Some(e) = validator.iter_errors(&arguments).next() {
            return Err(invalid("call", e.to_string()));
        }
    }
    let schema = match &request.response_format {
        request::ResponseFormat::JsonSchema(schema) => Some(schema.clone()),
        request::ResponseFormat::JsonObject => Some(json!({"type": "object"})),
        request::ResponseFormat::Text => None,
    };
    if let (Some(schema), Some(content), "stop") = (schema, &answer.content, answer.finish_reason) {
        let value: Value = serde_json::from_str(content).map_err(|e| invalid("JSON answer", e.to_string()))?;
        let validator = crate::schema::compile(&schema).map_err(|e| invalid("JSON answer", e.to_string()))?;
        if let Some(e) = validator.iter_errors(&value).next() {
            return Err(invalid("JSON answer", e.to_string()));
        }
    }
    Ok(())
}
