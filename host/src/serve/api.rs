//! The HTTP JSON API of `lightplanner serve` (axum). Loopback by default, answering only
//! requests addressed to a loopback host name; with a token set, every request must carry
//! `Authorization: Bearer TOKEN`.
//!
//! | method and path | what |
//! |---|---|
//! | `GET /health` | `{"ok": true, "robot": ...}` |
//! | `GET /skills` | the function list the model sees |
//! | `GET /packs` | the robot's packs: the version in use, every version kept, the reload log |
//! | `POST /packs/use` `{"name": N, "version": V}` | select a kept version (a version or a sha256 prefix) |
//! | `POST /packs/rollback` `{"name": N}` | back to the version in use before the last change |
//! | `POST /tasks` `{"task": NAME-OR-TASK, "seed": N}` | queue a shipped task or an inline one; `202 {"id": N}` |
//! | `GET /tasks` | every task's status |
//! | `GET /tasks/{id}` | one task's status (and summary when done) |
//! | `GET /tasks/{id}/events` | server-sent events: `token`, `event` (trace events), `reload`, `end` |
//! | `GET /tasks/{id}/trace` | the trace events so far, JSON lines |
//! | `POST /stop` `{}` | stop the running task after its step (the arm goes home), cancel the queue |
//!
//! Every POST must say `Content-Type: application/json` (a web page cannot send that without
//! the browser asking first), and a request from a page of another origin (`Origin` not this
//! server, or `Sec-Fetch-Site: cross-site`) is refused: no web page can stop the robot
//! ([`super::guard`], docs/reliability.md row 17).

use super::{Item, Shared};
use axum::extract::{Path, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde_json::{Value, json};
use std::convert::Infallible;
use std::sync::Arc;

#[derive(Clone)]
struct AppState {
    shared: Arc<Shared>,
    token: Option<Arc<str>>,
}

/// The API's routes over `shared`, requiring `token` when one is given.
pub fn router(shared: Arc<Shared>, token: Option<String>) -> Router {
    let state = AppState { shared, token: token.map(Into::into) };
    Router::new()
        .route("/health", get(health))
        .route("/skills", get(skills))
        .route("/packs", get(packs))
        .route("/packs/use", post(use_version))
        .route("/packs/rollback", post(rollback))
        .route("/tasks", get(tasks).post(submit))
        .route("/tasks/{id}", get(task))
        .route("/tasks/{id}/events", get(events))
        .route("/tasks/{id}/trace", get(trace))
        .route("/stop", post(stop))
        .layer(middleware::from_fn_with_state(state.clone(), authorize))
        .with_state(state)
}

fn error(status: StatusCode, message: impl Into<String>) -> Response {
    (status, Json(json!({"error": message.into()}))).into_response()
}

async fn authorize(State(state): State<AppState>, request: Request, next: Next) -> Response {
    match super::guard::admit(&request, state.token.as_deref()) {
        Ok(()) => next.run(request).await,
        Err((status, why)) => error(status, why),
    }
}

async fn health(State(s): State<AppState>) -> Json<Value> {
    Json(json!({"ok": true, "robot": s.shared.robot}))
}

async fn skills(State(s): State<AppState>) -> Json<Value> {
    Json(Value::Array(s.shared.tools()))
}

async fn packs(State(s): State<AppState>) -> Json<Value> {
    Json(s.shared.packs.list())
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct PackChoice {
    name: String,
    #[serde(default)]
    version: Option<String>,
}

type Body<T> = Result<Json<T>, axum::extract::rejection::JsonRejection>;

async fn use_version(State(s): State<AppState>, body: Body<PackChoice>) -> Response {
    let Ok(Json(choice)) = body else { return error(StatusCode::BAD_REQUEST, "body: {\"name\": N, \"version\": V}") };
    let Some(version) = choice.version else { return error(StatusCode::BAD_REQUEST, "give the version to use") };
    match s.shared.packs.select(&choice.name, &version) {
        Ok(v) => Json(v).into_response(),
        Err(e) => error(StatusCode::NOT_FOUND, e.to_string()),
    }
}

async fn rollback(State(s): State<AppState>, body: Body<PackChoice>) -> Response {
    let Ok(Json(choice)) = body else { return error(StatusCode::BAD_REQUEST, "body: {\"name\": N}") };
    match s.shared.packs.rollback(&choice.name) {
        Ok(v) => Json(v).into_response(),
        Err(e) => error(StatusCode::CONFLICT, e.to_string()),
    }
}

async fn tasks(State(s): State<AppState>) -> Json<Value> {
    Json(serde_json::to_value(s.shared.tasks()).unwrap_or_default())
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Submit {
    task: Value,
    #[serde(default)]
    seed: u64,
}

async fn submit(
    State(s): State<AppState>,
    body: Result<Json<Submit>, axum::extract::rejection::JsonRejection>,
) -> Response {
    let Json(body) = match body {
        Ok(b) => b,
        Err(e) => {
            return error(
                StatusCode::BAD_REQUEST,
                format!("body: {e} (expected {{\"task\": NAME or a task object, \"seed\": N}})"),
            );
        }
    };
    // Loading a task reads files: off the thread that answers every other request.
    let shared = s.shared.clone();
    match tokio::task::spawn_blocking(move || shared.submit(&body.task, body.seed)).await {
        Ok(Ok(id)) => (StatusCode::ACCEPTED, Json(json!({"id": id}))).into_response(),
        Ok(Err(e)) => error(StatusCode::BAD_REQUEST, e.to_string()),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, format!("the submit failed: {e}")),
    }
}

async fn task(State(s): State<AppState>, Path(id): Path<u64>) -> Response {
    match s.shared.task_status(id) {
        Some(t) => Json(t).into_response(),
        None => error(StatusCode::NOT_FOUND, format!("no task {id}")),
    }
}

async fn trace(State(s): State<AppState>, Path(id): Path<u64>) -> Response {
    let Some(t) = s.shared.task(id) else { return error(StatusCode::NOT_FOUND, format!("no task {id}")) };
    let mut body = String::new();
    for line in &t.stream {
        if let Ok(item) = serde_json::from_str::<Value>(line)
            && item["type"] == "event"
        {
            body.push_str(&item["event"].to_string());
            body.push('\n');
        }
    }
    ([(header::CONTENT_TYPE, "application/x-ndjson")], body).into_response()
}

async fn events(State(s): State<AppState>, Path(id): Path<u64>) -> Response {
    if matches!(s.shared.item(id, 0), Item::Gone) && s.shared.task_status(id).is_none() {
        return error(StatusCode::NOT_FOUND, format!("no task {id}"));
    }
    let shared = s.shared.clone();
    let changes = shared.subscribe();
    let stream =
        futures_util::stream::unfold((shared, changes, 0usize), move |(shared, mut changes, index)| async move {
            loop {
                match shared.item(id, index) {
                    Item::Line(line) => {
                        let kind = serde_json::from_str::<Value>(&line)
                            .ok()
                            .and_then(|v| v["type"].as_str().map(str::to_string))
                            .unwrap_or_else(|| "event".into());
                        let event = SseEvent::default().event(kind).data(&*line);
                        return Some((Ok::<_, Infallible>(event), (shared, changes, index + 1)));
                    }
                    Item::Gone => return None,
                    Item::Pending => {
                        if changes.changed().await.is_err() {
                            return None;
                        }
                    }
                }
            }
        });
    Sse::new(stream).keep_alive(KeepAlive::default()).into_response()
}

async fn stop(State(s): State<AppState>, body: Body<serde_json::Map<String, Value>>) -> Response {
    if body.is_err() {
        return error(StatusCode::BAD_REQUEST, "body: {} (a JSON object)");
    }
    Json(json!({"stopped": s.shared.stop()})).into_response()
}
