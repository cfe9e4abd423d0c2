//! The Model Context Protocol face of a [`Controller`] (rmcp's [`ServerHandler`]): the
//! robot's skills as tools, each skill's JSON Schema as its `inputSchema` (the text the
//! planner's LLM sees), every call's outcome as structured content, and the simulator's camera
//! picture and world state as resources. The tool list is the packs', known only at run time,
//! so it is built here rather than by rmcp's tool macros.

use super::controller::{CallReport, Controller};
use rmcp::model::{
    CallToolRequestParams, CallToolResponse, CallToolResult, Implementation, InitializeResult, ListResourcesResult,
    ListToolsResult, PaginatedRequestParams, ReadResourceRequestParams, ReadResourceResponse, ReadResourceResult,
    ServerCapabilities, SubscriptionFilter, Tool,
};
use rmcp::service::{NotificationContext, RequestContext, SubscriptionContext};
use rmcp::{ErrorData as McpError, RoleServer, ServerHandler};
use serde::de::DeserializeOwned;
use serde_json::{Value, json};
use std::sync::Arc;

/// The camera picture: the simulator's render with the latest detection's boxes drawn.
pub const CAMERA_URI: &str = "robot://camera.png";
/// The simulated world's state (objects, poses, what the gripper holds).
pub const WORLD_URI: &str = "robot://world.json";

/// One MCP server over the robot's one controller (cloned per HTTP session; all share it).
#[derive(Clone)]
pub struct RobotServer {
    controller: Arc<Controller>,
}

impl RobotServer {
    /// The server of `controller`.
    pub fn new(controller: Arc<Controller>) -> Self {
        Self { controller }
    }

    /// The tools now: each skill with its schema, marked read-only unless it moves something.
    pub fn tools(&self) -> Vec<Tool> {
        let robot = self.controller.robot();
        robot
            .tools()
            .iter()
            .map(|tool| {
                let function = &tool["function"];
                let name = function["name"].as_str().unwrap_or_default();
                let moves = robot.role(name).moves();
                typed(json!({
                    "name": name,
                    "description": function["description"],
                    "inputSchema": function["parameters"],
                    "annotations": {"readOnlyHint": !moves, "destructiveHint": false, "openWorldHint": moves},
                }))
            })
            .collect()
    }

    fn simulated(&self) -> bool {
        self.controller.robot().world_state().is_ok()
    }

    fn camera_png(&self) -> Result<Vec<u8>, McpError> {
        let detections = self.controller.latest_detections();
        let rendered = self.controller.robot().with_backend(move |b| crate::capability::sim::render(b, &detections));
        match rendered {
            Ok(Some(png)) => Ok(png),
            Ok(None) => Err(McpError::resource_not_found("the robot has no simulated camera to render", None)),
            Err(e) => Err(McpError::internal_error(format!("the camera: {e}"), None)),
        }
    }
}

/// An rmcp type from its JSON form (its structs are non-exhaustive; the JSON is the spec's).
fn typed<T: DeserializeOwned>(value: Value) -> T {
    serde_json::from_value(value).expect("the MCP shape is right")
}

/// The tool result of a call: the outcome as structured content and as its JSON text (for
/// clients that read only text); a failed or refused call is a tool error.
pub fn tool_result(report: &CallReport) -> CallToolResult {
    let structured = serde_json::to_value(report).expect("a report serializes");
    typed(json!({
        "content": [{"type": "text", "text": structured.to_string()}],
        "structuredContent": structured,
        "isError": !report.outcome.is_success(),
    }))
}

impl ServerHandler for RobotServer {
    fn get_info(&self) -> InitializeResult {
        let capabilities =
            ServerCapabilities::builder().enable_tools().enable_tool_list_changed().enable_resources().build();
        let robot = &self.controller.robot().profile.name;
        InitializeResult::new(capabilities)
            .with_server_info(Implementation::new("lightplanner", env!("CARGO_PKG_VERSION")))
            .with_instructions(format!(
                "The tools are the skills of robot '{robot}'. Detect objects first: an argument that \
                 is a box must be copied from a box a detection returned. A call that breaks a skill's \
                 schema, names a box no detection returned or leaves the safety envelope is refused \
                 before anything moves. Resources: {CAMERA_URI} (the camera picture with the latest \
                 detection's boxes) and {WORLD_URI} (the simulated world)."
            ))
    }

    async fn list_tools(
        &self,
        _request: Option<PaginatedRequestParams>,
        _context: RequestContext<RoleServer>,
    ) -> Result<ListToolsResult, McpError> {
        self.controller.refresh();
        Ok(typed(json!({"tools": self.tools()})))
    }

    fn get_tool(&self, name: &str) -> Option<Tool> {
        self.tools().into_iter().find(|t| t.name == name)
    }

    async fn call_tool(
        &self,
        request: CallToolRequestParams,
        _context: RequestContext<RoleServer>,
    ) -> Result<CallToolResponse, McpError> {
        let name = request.name.to_string();
        let arguments = Value::Object(request.arguments.unwrap_or_default());
        let controller = self.controller.clone();
        let skill = name.clone();
        let report = tokio::task::spawn_blocking(move || controller.call(&skill, arguments))
            .await
            .map_err(|e| McpError::internal_error(format!("the call of '{name}' failed: {e}"), None))?;
        match report {
            Some(report) => Ok(tool_result(&report).into()),
            None => {
                let known = self.controller.robot().skill_names().join(", ");
                Err(McpError::invalid_params(format!("no tool named '{name}'; the tools are: {known}"), None))
            }
        }
    }

    async fn list_resources(
        &self,
        _request: Option<PaginatedRequestParams>,
        _context: RequestContext<RoleServer>,
    ) -> Result<ListResourcesResult, McpError> {
        let resources = if self.simulated() {
            json!([
                {"uri": CAMERA_URI, "name": "camera", "mimeType": "image/png",
                 "description": "The camera picture (640x480) with the latest detection's boxes drawn and labelled."},
                {"uri": WORLD_URI, "name": "world", "mimeType": "application/json",
                 "description": "The simulated world: every object's pose and state, what the gripper holds."},
            ])
        } else {
            json!([])
        };
        Ok(typed(json!({"resources": resources})))
    }

    async fn read_resource(
        &self,
        request: ReadResourceRequestParams,
        _context: RequestContext<RoleServer>,
    ) -> Result<ReadResourceResponse, McpError> {
        use base64::Engine;
        let contents = match request.uri.as_str() {
            CAMERA_URI => {
                let server = self.clone();
                let png = tokio::task::spawn_blocking(move || server.camera_png())
                    .await
                    .map_err(|e| McpError::internal_error(format!("the camera: {e}"), None))??;
                let blob = base64::engine::general_purpose::STANDARD.encode(png);
                json!({"uri": CAMERA_URI, "mimeType": "image/png", "blob": blob})
            }
            WORLD_URI => {
                let state = self
                    .controller
                    .robot()
                    .world_state()
                    .map_err(|e| McpError::resource_not_found(format!("{WORLD_URI}: {e}"), None))?;
                let text = serde_json::to_string_pretty(&state).expect("a world state serializes");
                json!({"uri": WORLD_URI, "mimeType": "application/json", "text": text})
            }
            other => {
                return Err(McpError::resource_not_found(
                    format!("no resource '{other}'; there are {CAMERA_URI} and {WORLD_URI}"),
                    None,
                ));
            }
        };
        let result: ReadResourceResult = typed(json!({"contents": [contents]}));
        Ok(result.into())
    }

    fn accepted_subscription_filter(&self, requested: &SubscriptionFilter) -> Option<SubscriptionFilter> {
        let mut accepted = SubscriptionFilter::new();
        accepted.tools_list_changed = requested.tools_list_changed;
        Some(accepted)
    }

    /// A `subscriptions/listen` stream (protocol 2026-07-28): a tool-list change per reload.
    async fn listen(&self, context: SubscriptionContext) -> Result<(), McpError> {
        let mut changed = self.controller.subscribe();
        loop {
            tokio::select! {
                () = context.cancelled() => return Ok(()),
                moved = changed.changed() => {
                    if moved.is_err() || context.sink().notify_tool_list_changed().await.is_err() {
                        return Ok(());
                    }
                }
            }
        }
    }

    /// A session of the older handshake protocols: its notifications go to its peer.
    async fn on_initialized(&self, context: NotificationContext<RoleServer>) {
        let mut changed = self.controller.subscribe();
        let peer = context.peer;
        tokio::spawn(async move {
            while changed.changed().await.is_ok() {
                if peer.notify_tool_list_changed().await.is_err() {
                    break;
                }
            }
        });
    }
}
