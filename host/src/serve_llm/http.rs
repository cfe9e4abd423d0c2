//! The HTTP side of `serve-llm` (axum), in OpenAI's shapes:
//!
//! | method and path | what |
//! |---|---|
//! | `POST /v1/chat/completions` | a chat completion, or with `"stream": true` server-sent `chat.completion.chunk`s ending in `data: [DONE]` |
//! | `GET /v1/models` | the one served model |
//! | `GET /health` | `{"ok": true, "model": ..., "requests": {"answered", "failed", "cancelled"}}` |
//!
//! The token, Host and Origin rules are `serve`'s ([`crate::serve::guard`]); every error is
//! `{"error": {"message", "type", "param", "code"}}` with its status (400 bad request, 401, 403,
//! 404 unknown model or path, 413 body too large, 415, 429 queue full, 500, 503).

use super::reply::Delta;
use super::{ApiError, Done, Event, LlmServer, QueueError};
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::StatusCode;
use axum::middleware::{self, Next};
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde_json::{Value, json};
use std::convert::Infallible;
use std::sync::Arc;
use tokio::sync::mpsc::UnboundedReceiver;

/// Largest request body (bytes): long chats with tools fit many times over.
pub const MAX_BODY_BYTES: usize = 4 << 20;

#[derive(Clone)]
struct AppState {
    server: Arc<LlmServer>,
    token: Option<Arc<str>>,
}

/// The routes over `server`, requiring `token` when one is given.
pub fn router(server: Arc<LlmServer>, token: Option<String>) -> Router {
    let state = AppState { server, token: token.map(Into::into) };
    Router::new()
        .route("/v1/chat/completions", post(chat))
        .route("/v1/models", get(models))
        .route("/health", get(health))
        .fallback(|| async { error(&not_found("no such endpoint: POST /v1/chat/completions, GET /v1/models")) })
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(middleware::from_fn_with_state(state.clone(), authorize))
        .with_state(state)
}

fn not_found(message: impl Into<String>) -> ApiError {
    ApiError { status: 404, kind: "invalid_request_error", message: message.into(), param: None, code: None }
}

fn error(e: &ApiError) -> Response {
    let status = StatusCode::from_u16(e.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
    (status, Json(e.body())).into_response()
}

async fn authorize(State(state): State<AppState>, request: Request, next: Next) -> Response {
    match crate::serve::guard::admit(&request, state.token.as_deref()) {
        Ok(()) => next.run(request).await,
        Err((status, message)) => {
            let kind =
                if status == StatusCode::UNAUTHORIZED { "authentication_error" } else { "invalid_request_error" };
            error(&ApiError { status: status.as_u16(), kind, message, param: None, code: None })
        }
    }
}

async fn health(State(s): State<AppState>) -> Json<Value> {
    Json(json!({"ok": true, "model": s.server.model, "requests": s.server.counts.body()}))
}

async fn models(State(s): State<AppState>) -> Json<Value> {
    Json(json!({
        "object": "list",
        "data": [{"id": s.server.model, "object": "model", "created": s.server.created, "owned_by": "lightplanner"}],
    }))
}

async fn chat(State(s): State<AppState>, body: Result<Bytes, axum::extract::rejection::BytesRejection>) -> Response {
    let body = match body {
        Ok(body) => body,
        Err(e) => {
            let status = e.status().as_u16();
            let kind = "invalid_request_error";
            return error(&ApiError { status, kind, message: format!("the body: {e}"), param: None, code: None });
        }
    };
    let value: Value = match serde_json::from_slice(&body) {
        Ok(v) => v,
        Err(e) => return error(&ApiError::invalid(format!("the body is not JSON: {e}"))),
    };
    let request = match super::request::parse(&value) {
        Ok(r) => r,
        Err(e) => return error(&e.into()),
    };
    if !s.server.serves(&request.model) {
        let mut e = not_found(format!(
            "the model '{}' does not exist here: this server serves '{}' (or call it 'default')",
            request.model, s.server.model
        ));
        e.param = Some("model".into());
        e.code = Some("model_not_found");
        return error(&e);
    }
    let (stream, include_usage) = (request.stream, request.include_usage);
    let (events, mut answers) = tokio::sync::mpsc::unbounded_channel();
    let id = match s.server.submit(request, events) {
        Ok(id) => format!("chatcmpl-{id}"),
        Err(QueueError::Full) => {
            let message = "the server is busy: its queue of requests is full; retry later";
            return error(&ApiError {
                status: 429,
                kind: "rate_limit_error",
                message: message.into(),
                param: None,
                code: None,
            });
        }
        Err(QueueError::Gone) => {
            return error(&ApiError {
                status: 503,
                kind: "server_error",
                message: "the model worker has stopped".into(),
                param: None,
                code: None,
            });
        }
    };
    // The first event says whether there is an answer at all: a request the worker refuses
    // (context too long, a grammar that does not compile) gets its status, not a 200 stream.
    let Some(first) = answers.recv().await else {
        return error(&ApiError::server("the model worker dropped the request"));
    };
    if let Event::Failed(e) = &first {
        return error(e);
    }
    let meta = Meta { id, model: s.server.model.clone(), created: now() };
    if stream { streamed(meta, first, answers, include_usage) } else { whole(meta, first, answers).await }
}

/// What every chunk and answer carries.
#[derive(Clone)]
struct Meta {
    id: String,
    model: String,
    created: u64,
}

fn now() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs())
}

/// The answer as one `chat.completion` object.
async fn whole(meta: Meta, first: Event, mut answers: UnboundedReceiver<Event>) -> Response {
    let mut next = Some(first);
    loop {
        match next.take().or(answers.recv().await) {
            Some(Event::Delta(_)) => {}
            Some(Event::Done(done)) => return Json(completion(&meta, &done)).into_response(),
            Some(Event::Failed(e)) => return error(&e),
            None => return error(&ApiError::server("the model worker dropped the request")),
        }
    }
}

fn completion(meta: &Meta, done: &Done) -> Value {
    let answer = &done.answer;
    let mut message = json!({"role": "assistant", "content": answer.content});
    if let Some(call) = &answer.call {
        message["tool_calls"] = json!([{
            "id": call.id, "type": "function", "function": {"name": call.name, "arguments": call.arguments},
        }]);
    }
    json!({
        "id": meta.id,
        "object": "chat.completion",
        "created": meta.created,
        "model": meta.model,
        "choices": [{"index": 0, "message": message, "finish_reason": answer.finish_reason, "logprobs": null}],
        "usage": done.usage.body(),
        "timings": {"prefill_ms": done.timings.0, "decode_ms": done.timings.1},
    })
}

/// The answer as server-sent `chat.completion.chunk`s: the role, the deltas as they come, the
/// finish reason, the usage if asked, `[DONE]`. A failure after the first delta (a server
/// fault) is sent as an `error` chunk before `[DONE]`.
fn streamed(meta: Meta, first: Event, answers: UnboundedReceiver<Event>, include_usage: bool) -> Response {
    let head = chunk(&meta, json!({"role": "assistant", "content": ""}), None);
    let state = (meta, Some(first), answers, false);
    let body = futures_util::stream::unfold(state, move |(meta, mut first, mut answers, done)| async move {
        if done {
            return None;
        }
        let event = match first.take() {
            Some(e) => Some(e),
            None => answers.recv().await,
        };
        let (lines, done) = match event {
            Some(Event::Delta(delta)) => (vec![chunk(&meta, delta_body(&delta), None)], false),
            Some(Event::Done(d)) => {
                let mut lines = vec![chunk(&meta, json!({}), Some(d.answer.finish_reason))];
                if include_usage {
                    let mut usage = chunk(&meta, json!({}), None);
                    usage["choices"] = json!([]);
                    usage["usage"] = d.usage.body();
                    lines.push(usage);
                }
                (lines, true)
            }
            Some(Event::Failed(e)) => (vec![e.body()], true),
            None => (vec![ApiError::server("the model worker dropped the request").body()], true),
        };
        let mut events: Vec<Result<SseEvent, Infallible>> =
            lines.iter().map(|l| Ok(SseEvent::default().data(l.to_string()))).collect();
        if done {
            events.push(Ok(SseEvent::default().data("[DONE]")));
        }
        Some((futures_util::stream::iter(events), (meta, None, answers, done)))
    });
    let head = futures_util::stream::once(async move { Ok(SseEvent::default().data(head.to_string())) });
    use futures_util::StreamExt;
    Sse::new(head.chain(body.flatten())).keep_alive(KeepAlive::default()).into_response()
}

fn chunk(meta: &Meta, delta: Value, finish_reason: Option<&str>) -> Value {
    json!({
        "id": meta.id,
        "object": "chat.completion.chunk",
        "created": meta.created,
        "model": meta.model,
        "choices": [{"index": 0, "delta": delta, "finish_reason": finish_reason, "logprobs": null}],
    })
}

fn delta_body(delta: &Delta) -> Value {
    match delta {
        Delta::Content(text) => json!({"content": text}),
        Delta::CallStart { id, name } => json!({"tool_calls": [{
            "index": 0, "id": id, "type": "function", "function": {"name": name, "arguments": ""},
        }]}),
        Delta::Arguments(text) => json!({"tool_calls": [{"index": 0, "function": {"arguments": text}}]}),
    }
}
