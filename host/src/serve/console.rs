//! The web console `serve` shows at `/`: one framework-free page (`console/index.html`,
//! `console.js`, `console.css`) embedded in the binary, so there is no build step and no CDN.
//! The page holds no data: it is served without the token (a browser cannot send a header
//! when it opens a URL), and everything it shows comes from the API, through the same token,
//! Host and Origin rules as any client ([`super::guard`]). Every response carries a content
//! security policy that allows only this server's own scripts, styles, images and requests.

use super::Shared;
use axum::Router;
use axum::extract::{Request, State};
use axum::http::{HeaderValue, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use serde_json::{Value, json};
use std::sync::Arc;

/// The policy every response carries: nothing from elsewhere, no inline script or style, no
/// framing, no form posts; pictures may be the page's own blob URLs (the camera frames it
/// fetches with the token).
pub const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; style-src 'self'; \
     img-src 'self' blob:; connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

const INDEX: &str = include_str!("console/index.html");
const SCRIPT: &str = include_str!("console/console.js");
const STYLE: &str = include_str!("console/console.css");

/// The page and its two assets (no data, so no token).
pub fn assets() -> Router {
    Router::new()
        .route("/", get(|| async { ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], INDEX) }))
        .route("/console.js", get(|| async { ([(header::CONTENT_TYPE, "text/javascript; charset=utf-8")], SCRIPT) }))
        .route("/console.css", get(|| async { ([(header::CONTENT_TYPE, "text/css; charset=utf-8")], STYLE) }))
}

/// Add the content security policy (and no MIME sniffing) to a response.
pub async fn secure_headers(request: Request, next: Next) -> Response {
    let mut response = next.run(request).await;
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_SECURITY_POLICY, HeaderValue::from_static(CONTENT_SECURITY_POLICY));
    headers.insert(header::X_CONTENT_TYPE_OPTIONS, HeaderValue::from_static("nosniff"));
    headers.insert(header::REFERRER_POLICY, HeaderValue::from_static("no-referrer"));
    response
}

/// `GET /console/info`: what the page shows before any task: the robot, its grants and skills,
/// the models a task may choose, the shipped tasks and scenes.
pub async fn info(State(shared): State<Arc<Shared>>) -> impl IntoResponse {
    axum::Json(info_of(&shared))
}

fn info_of(shared: &Shared) -> Value {
    let profile = shared.packs.profile();
    let tasks: Vec<String> = crate::task::builtin_tasks()
        .into_iter()
        .filter(|name| {
            crate::task::Task::load_from(&crate::catalog::Location::Builtin(format!("tasks/{name}.json")))
                .is_ok_and(|t| t.robot() == profile.name)
        })
        .collect();
    json!({
        "robot": profile.name,
        "description": profile.description,
        "backend": profile.backend,
        "grants": profile.grants.iter().map(|g| g.to_string()).collect::<Vec<_>>(),
        "skills": shared.tools(),
        "models": shared.models(),
        "tasks": tasks,
        "scenes": crate::catalog::builtin_scenes(),
        "scene": profile.scene,
    })
}
