//! `lightplanner mcp`: a robot's skills as Model Context Protocol tools, for agent users (an
//! IDE, a desktop assistant, any MCP client), over stdio or streamable HTTP, with the official
//! Rust SDK (rmcp). The client takes the planner's place: every call is checked as a planner's
//! is ([`crate::dispatch`]), one at a time, through one [`controller::Controller`].

pub mod controller;
pub mod server;

use crate::robot::control::ControlLock;
use crate::robot::{Backing, Robot};
use crate::serve::packs::PackRegistry;
use controller::{Controller, Operator};
use rmcp::ServiceExt;
use rmcp::transport::streamable_http_server::session::local::LocalSessionManager;
use rmcp::transport::{StreamableHttpServerConfig, StreamableHttpService};
use server::RobotServer;
use std::sync::Arc;
use std::time::Duration;

/// Why the MCP server could not start or serve.
#[derive(Debug, thiserror::Error)]
pub enum McpError {
    /// The robot's profile or packs did not load.
    #[error(transparent)]
    Robot(#[from] crate::robot::LoadError),
    /// The pack registry did not load.
    #[error(transparent)]
    Packs(#[from] crate::serve::ServeError),
    /// The simulator's scene did not load.
    #[error(transparent)]
    Scene(#[from] crate::diagnostic::Diagnostic),
    /// The control lock or the reload watcher.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// The protocol session failed (its handshake, its transport).
    #[error("the MCP session: {0}")]
    Session(String),
}

/// How often the packs on disk are looked at for a reload.
const RELOAD_POLL: Duration = Duration::from_millis(250);

/// Open the robot `robot` (a built-in profile or a path) on `scene` (default: the profile's)
/// at `seed`, with its packs watched for reloads, asking `operator` before each motion.
pub fn open(
    robot: &str,
    scene: Option<&str>,
    seed: u64,
    operator: Option<Operator>,
) -> Result<Arc<Controller>, McpError> {
    let location = crate::robot::resolve_robot(robot)?;
    let registry = Arc::new(PackRegistry::load(&location)?);
    let profile = registry.profile();
    let backend = Backing::Profile { scene, seed }.backend(&profile, &location)?;
    let (generation, packs) = registry.current();
    let robot = Robot::with_packs(profile, location, packs, backend);
    let lock = ControlLock::open(&robot.profile.name, robot.profile.backend != "sim")?;
    registry.watch(RELOAD_POLL);
    let controller = Arc::new(Controller::new(robot, registry, generation, lock, operator));
    let watched = Arc::downgrade(&controller);
    std::thread::Builder::new().name("lightplanner-mcp-reload".into()).spawn(move || {
        while let Some(controller) = watched.upgrade() {
            controller.refresh();
            drop(controller);
            std::thread::sleep(RELOAD_POLL);
        }
    })?;
    Ok(controller)
}

/// Serve `controller` on stdin/stdout until the client closes them.
pub async fn serve_stdio(controller: Arc<Controller>) -> Result<(), McpError> {
    let running = RobotServer::new(controller)
        .serve(rmcp::transport::stdio())
        .await
        .map_err(|e| McpError::Session(format!("the handshake: {e}")))?;
    running.waiting().await.map_err(|e| McpError::Session(e.to_string()))?;
    Ok(())
}

/// The streamable HTTP endpoint at `/mcp`, under the same token, Host and Origin rules as
/// `serve` ([`crate::serve::guard`]); every session shares the one controller.
pub fn http_router(controller: Arc<Controller>, token: Option<String>) -> axum::Router {
    // The Host rule is the guard's (loopback names without a token, any with one).
    let config = StreamableHttpServerConfig::default().with_allowed_hosts(Vec::<String>::new());
    let service = StreamableHttpService::new(
        move || Ok(RobotServer::new(controller.clone())),
        LocalSessionManager::default().into(),
        config,
    );
    let token: Option<Arc<str>> = token.map(Into::into);
    axum::Router::new().route_service("/mcp", service).layer(axum::middleware::from_fn(
        move |request: axum::extract::Request, next: axum::middleware::Next| {
            let token = token.clone();
            async move {
                use axum::response::IntoResponse;
                match crate::serve::guard::admit(&request, token.as_deref()) {
                    Ok(()) => next.run(request).await,
                    Err((status, why)) => (status, axum::Json(serde_json::json!({"error": why}))).into_response(),
                }
            }
        },
    ))
}
