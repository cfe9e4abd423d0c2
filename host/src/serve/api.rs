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
//! | `GET /` | the web console (no data: served without the token; [`super::console`]) |
//! | `GET /console/info` | the robot, grants, skills, models, shipped tasks and scenes |
//! | `POST /tasks` `{"task": NAME-OR-TASK \| "task_spec": TASK \| "instruction": TEXT, "scene": S, "seed": N, "model": M, "approve": B}` | queue a task; `202 {"id": N}` |
//! | `GET /tasks` | every task's status |
//! | `GET /tasks/{id}` | one task's status (and summary when done) |
//! | `GET /tasks/{id}/events` | server-sent events: `token`, `event` (trace events), `reload`, `end` |
//! | `GET /tasks/{id}/trace` | the trace events so far, JSON lines |
//! | `POST /tasks/{id}/approve` `{"accept": B}` | answer the running task's approval question |
//! | `GET /tasks/{id}/frames/{step}` | the camera picture of a detection step (PNG, boxes drawn) |
//! | `POST /stop` `{}` | stop the running task: a motion running now is cut off (the arm holds), else after its step (the arm goes home); cancel the queue |
//! | `POST /estop` `{}` | emergency stop: cut off the running skill now, the arm holds where it is (no homing), cancel the queue |
//! | `GET /metrics` | Prometheus text: tasks by state, steps, refusals, step time, queue length |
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
    let state = AppState { shared: shared.clone(), token: token.map(Into::into) };
    let info = Router::new().route("/console/info", get(super::console::info)).with_state(shared);
    let api = Router::new()
        .route("/health", get(health))
        .route("/skills", get(skills))
        .route("/packs", get(packs))
        .route("/packs/use", post(use_version))
        .route("/packs/rollback", post(rollback))
        .route("/tasks", get(tasks).post(submit))
        .route("/tasks/{id}", get(task))
        .route("/tasks/{id}/events", get(events))
        .route("/tasks/{id}/trace", get(trace))
        .route("/tasks/{id}/approve", post(approve))
        .route("/tasks/{id}/frames/{step}", get(frame))
        .route("/stop", post(stop))
        .route("/estop", post(estop))
        .route("/metrics", get(metrics))
        .with_state(state.clone())
        .merge(info)
        .layer(middleware::from_fn_with_state(state, authorize));
    api.merge(super::console::assets()).layer(middleware::from_fn(super::console::secure_headers))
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

/// One submit shape: a shipped task's name or a task object as `task` (or `task_spec`), or an
/// instruction in a scene; with the world seed, the model and whether to ask before motions.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Submit {
    #[serde(default)]
    task: Option<Value>,
    #[serde(default)]
    task_spec: Option<Value>,
    #[serde(default)]
    instruction: Option<String>,
    #[serde(default)]
    scene: Option<String>,
    #[serde(default)]
    seed: u64,
    #[serde(default)]
    model: Option<String>,
    #[serde(default)]
    approve: bool,
}

const SUBMIT_SHAPE: &str = "{\"task\": NAME | \"task_spec\": {...} | \"instruction\": TEXT, \"scene\": NAME; \
     \"seed\": N, \"model\": NAME, \"approve\": BOOL}";

impl Submit {
    fn read(self, shared: &super::Shared) -> Result<super::Submission, super::ServeError> {
        let refused = |why: String| super::ServeError::Refused(why);
        if self.scene.is_some() && self.instruction.is_none() {
            return Err(refused("\"scene\" goes with \"instruction\" (a task names its own scene)".into()));
        }
        let (task, shown) = match (self.task, self.task_spec, self.instruction) {
            (Some(task), None, None) => shared.rules().resolve(&task)?,
            (None, Some(spec @ Value::Object(_)), None) => shared.rules().resolve(&spec)?,
            (None, Some(_), None) => return Err(refused("\"task_spec\" is a task object".into())),
            (None, None, Some(instruction)) => {
                let scene = self
                    .scene
                    .ok_or_else(|| refused("an instruction needs its \"scene\" (a built-in scene)".into()))?;
                super::submit::free_text(&instruction, &scene)?
            }
            _ => return Err(refused(format!("give one of task, task_spec or instruction: {SUBMIT_SHAPE}"))),
        };
        Ok(super::Submission { task, shown, seed: self.seed, model: self.model, approve: self.approve })
    }
}

async fn submit(
    State(s): State<AppState>,
    body: Result<Json<Submit>, axum::extract::rejection::JsonRejection>,
) -> Response {
    let Json(body) = match body {
        Ok(b) => b,
        Err(e) => {
            return error(StatusCode::BAD_REQUEST, format!("body: {e} (expected {SUBMIT_SHAPE})"));
        }
    };
    // Loading a task reads files: off the thread that answers every other request.
    let shared = s.shared.clone();
    match tokio::task::spawn_blocking(move || body.read(&shared).and_then(|submission| shared.submit(submission))).await
    {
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

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Answer {
    accept: bool,
}

async fn approve(State(s): State<AppState>, Path(id): Path<u64>, body: Body<Answer>) -> Response {
    let Ok(Json(answer)) = body else { return error(StatusCode::BAD_REQUEST, "body: {\"accept\": true|false}") };
    match s.shared.approvals.answer(id, answer.accept) {
        Ok(step) => Json(json!({"task": id, "step": step, "accept": answer.accept})).into_response(),
        Err(e) => error(StatusCode::CONFLICT, e.to_string()),
    }
}

async fn frame(State(s): State<AppState>, Path((id, step)): Path<(u64, usize)>) -> Response {
    match s.shared.frame(id, step) {
        Some(png) => ([(header::CONTENT_TYPE, "image/png")], png.to_vec()).into_response(),
        None => error(StatusCode::NOT_FOUND, format!("task {id} has no camera picture of step {step}")),
    }
}

async fn metrics(State(s): State<AppState>) -> Response {
    use std::fmt::Write;
    use std::sync::atomic::Ordering::Relaxed;
    let tasks = s.shared.tasks();
    let counters = &s.shared.counters;
    let mut out = String::new();
    let _ =
        writeln!(out, "# HELP lightplanner_tasks Tasks the server holds, by state.\n# TYPE lightplanner_tasks gauge");
    for state in ["queued", "running", "done", "error"] {
        let n = tasks.iter().filter(|t| serde_json::to_value(t.state).is_ok_and(|v| v == state)).count();
        let _ = writeln!(out, "lightplanner_tasks{{state=\"{state}\"}} {n}");
    }
    let succeeded = tasks.iter().filter(|t| t.summary.as_ref().is_some_and(|s| s["success"] == true)).count();
    let _ = writeln!(
        out,
        "# HELP lightplanner_tasks_succeeded Finished tasks whose goal was reached.\n# TYPE lightplanner_tasks_succeeded gauge\nlightplanner_tasks_succeeded {succeeded}"
    );
    let _ = writeln!(
        out,
        "# HELP lightplanner_queue_length Tasks waiting for the robot.\n# TYPE lightplanner_queue_length gauge\nlightplanner_queue_length {}",
        s.shared.queued()
    );
    let _ = writeln!(
        out,
        "# HELP lightplanner_steps_total Planner steps run.\n# TYPE lightplanner_steps_total counter\nlightplanner_steps_total {}",
        counters.steps.load(Relaxed)
    );
    let _ = writeln!(
        out,
        "# HELP lightplanner_refusals_total Actions refused before anything moved.\n# TYPE lightplanner_refusals_total counter\nlightplanner_refusals_total {}",
        counters.refusals.load(Relaxed)
    );
    let seconds = counters.step_us.load(Relaxed) as f64 / 1e6;
    let _ = writeln!(
        out,
        "# HELP lightplanner_step_seconds_total Time of all steps (model, checks, skill).\n# TYPE lightplanner_step_seconds_total counter\nlightplanner_step_seconds_total {seconds}"
    );
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")], out).into_response()
}

async fn stop(State(s): State<AppState>, body: Body<serde_json::Map<String, Value>>) -> Response {
    if body.is_err() {
        return error(StatusCode::BAD_REQUEST, "body: {} (a JSON object)");
    }
    Json(json!({"stopped": s.shared.stop()})).into_response()
}

async fn estop(State(s): State<AppState>, body: Body<serde_json::Map<String, Value>>) -> Response {
    if body.is_err() {
        return error(StatusCode::BAD_REQUEST, "body: {} (a JSON object)");
    }
    Json(json!({"estopped": s.shared.estop()})).into_response()
}
