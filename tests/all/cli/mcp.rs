//! `lightplanner mcp` driven by the official MCP Python SDK (`tests/clients/mcp_client.py`, its
//! package pinned in `tests/clients/requirements.txt` and installed by the README's test
//! command) over stdio and streamable HTTP, the operator's veto under `--approve`, and the
//! one-controller rule. Without Python or the package these tests fail and say what is missing.

use super::repo_copy;
use crate::support::{Listening, bin, repo_root, spawn_listening};
use lightplanner::robot::control::ControlLock;
use serde_json::{Value, json};
use std::io::Write;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};

/// Run the client script with `args`; its stdout when every check passed.
fn client(args: &[&str], env: &[(&str, &str)], log: &str) -> String {
    let script = repo_root().join("tests/clients/mcp_client.py");
    let output = Command::new("python3")
        .arg(&script)
        .args(args)
        .envs(env.iter().copied())
        .output()
        .unwrap_or_else(|e| {
            panic!("python3 does not run ({e}): install Python 3 and `python3 -m pip install -r tests/clients/requirements.txt`")
        });
    let stdout = String::from_utf8_lossy(&output.stdout).to_string();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success() && stdout.contains("checks passed"),
        "{} failed (a missing package? `python3 -m pip install -r tests/clients/requirements.txt`):\n{stdout}\n{stderr}\n\
         --- lightplanner mcp ---\n{log}",
        script.display(),
    );
    stdout
}

/// An `mcp --http` process on a free loopback port, killed when dropped.
struct HttpServer {
    process: Listening,
    /// `http://127.0.0.1:PORT/mcp`.
    url: String,
    log: Arc<Mutex<String>>,
}

impl HttpServer {
    fn start(extra: &[&str]) -> Self {
        let mut cmd = bin();
        cmd.args(["mcp", "--http", "127.0.0.1:0"]).args(extra).stdin(Stdio::piped()).stdout(Stdio::null());
        let process = spawn_listening(cmd, |line| {
            line.strip_prefix("lightplanner mcp: ")
                .and_then(|rest| rest.split_once(" on "))
                .map(|(_, url)| url.trim().to_string())
        });
        let (url, log) = (process.found.clone(), process.log.clone());
        Self { process, url, log }
    }
}

/// The round-trip figures the client printed.
fn round_trips(stdout: &str) -> Value {
    let line = stdout.lines().find_map(|l| l.strip_prefix("round trips: ")).expect("the client times its calls");
    serde_json::from_str(line).unwrap()
}

#[test]
fn the_official_mcp_client_drives_the_robot_over_stdio() {
    // A copy of the packs, so the client can edit one and see the reload announced.
    let copy = repo_copy();
    let profile = copy.path().join("robots/ur3-tabletop.toml");
    let manifest = copy.path().join("plugins/tabletop/pack.toml");
    let binary = env!("CARGO_BIN_EXE_lightplanner");
    let args =
        ["stdio", "--bin", binary, "--robot", profile.to_str().unwrap(), "--manifest", manifest.to_str().unwrap()];
    let stdout = client(&args, &[], "(stdio)");
    assert_eq!(round_trips(&stdout)["failures"], 0, "{stdout}");
    assert!(stdout.contains("ok: a pack reload notifies that the tool list changed"), "{stdout}");
}

#[test]
fn the_official_mcp_client_drives_the_robot_over_http() {
    let copy = repo_copy();
    let profile = copy.path().join("robots/ur3-tabletop.toml");
    let manifest = copy.path().join("plugins/tabletop/pack.toml");
    let token = "a-test-token-of-some-length";
    let server = HttpServer::start(&["--robot", profile.to_str().unwrap(), "--token", token]);
    let args = ["http", "--url", &server.url, "--token", token, "--manifest", manifest.to_str().unwrap()];
    let stdout = client(&args, &[], &server.log.lock().unwrap().clone());
    assert_eq!(round_trips(&stdout)["failures"], 0, "{stdout}");
    for check in ["a request from a foreign web page is refused", "a request without the token is refused"] {
        assert!(stdout.contains(&format!("ok: {check}")), "{stdout}");
    }
}

#[test]
fn an_operator_who_declines_stops_the_motion_over_mcp() {
    let mut server = HttpServer::start(&["--approve"]);
    // One answer for the one valid motion the client makes; a detection asks nothing.
    server.process.child.stdin.as_mut().unwrap().write_all(b"n\n").unwrap();
    let log = server.log.clone();
    let args = ["http", "--url", &server.url, "--refused", "declined"];
    client(&args, &[("LIGHTPLANNER_MCP_CALLS", "3")], &log.lock().unwrap().clone());
    // The question has no newline after it: the log has it once the process has ended.
    drop(server);
    let asked = (0..100)
        .map(|_| {
            std::thread::sleep(std::time::Duration::from_millis(20));
            log.lock().unwrap().clone()
        })
        .find(|text| text.contains("Run pick"));
    assert!(asked.is_some(), "the operator was not asked: {}", log.lock().unwrap().clone());
}

#[test]
fn a_motion_is_refused_while_another_controller_holds_the_robot() {
    // A profile of its own name: the lock is per robot name, and other tests use the shipped one.
    let copy = repo_copy();
    let profile = copy.path().join("robots/ur3-tabletop.toml");
    let text = std::fs::read_to_string(&profile).unwrap();
    std::fs::write(&profile, text.replace("name = \"ur3-tabletop\"", "name = \"ur3-lock-test\"")).unwrap();
    let controller = lightplanner::mcp::open(profile.to_str().unwrap(), None, 0, None).unwrap();
    let detected = controller.call("2dDetection", json!({"object": "red block"})).unwrap();
    assert!(detected.outcome.is_success(), "{detected:?}");
    let bbox = detected.outcome.result.as_ref().unwrap()[0]["box"].clone();
    let pick = json!({"object": "red block", "box": bbox});

    let lock = ControlLock::open("ur3-lock-test", false).unwrap();
    let held = lock.try_hold().unwrap().expect("nobody holds it yet");
    let before = controller.robot().world_state().unwrap();
    let refused = controller.call("pick", pick.clone()).unwrap();
    assert!(!refused.executed && !refused.outcome.is_success(), "{refused:?}");
    assert!(refused.outcome.feedback.as_deref().unwrap().contains("busy"), "{refused:?}");
    assert_eq!(controller.robot().world_state().unwrap(), before, "the world moved while the lock was held");
    // A detection moves nothing and needs no lock.
    assert!(controller.call("2dDetection", json!({"object": "blue block"})).unwrap().outcome.is_success());

    drop(held);
    let picked = controller.call("pick", pick).unwrap();
    assert!(picked.executed && picked.outcome.is_success(), "{picked:?}");
    assert!(controller.robot().world_state().unwrap().held.is_some());
    assert!(controller.call("nosuchskill", json!({})).is_none());
}

#[test]
fn serve_also_serves_the_skills_over_mcp() {
    let server = super::Server::start(&["--mcp"]);
    let url = format!("http://{}/mcp", server.addr);
    let stdout = client(&["http", "--url", &url], &[("LIGHTPLANNER_MCP_CALLS", "3")], "(serve --mcp)");
    assert_eq!(round_trips(&stdout)["failures"], 0, "{stdout}");
    // The task API is still there beside it.
    let (status, _) = server.request("GET", "/skills", None, &[]);
    assert_eq!(status, 200);
}

#[test]
fn a_planner_task_in_serve_excludes_mcp_motion() {
    // A model endpoint that accepts and never answers: the task stays running, holding the robot.
    let silent = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let model = format!("openai:http://{}/v1", silent.local_addr().unwrap());
    std::thread::spawn(move || {
        let held: Vec<_> = silent.incoming().take(16).collect();
        std::thread::sleep(std::time::Duration::from_secs(600));
        drop(held);
    });
    let server = super::Server::start_with(&model, &["--mcp"]);
    let (status, body) = server.request("POST", "/tasks", Some(r#"{"task": "pick-largest-block"}"#), &[]);
    assert_eq!(status, 202, "{body}");
    let id = serde_json::from_str::<Value>(&body).unwrap()["id"].as_u64().unwrap();
    let running = (0..200).any(|_| {
        std::thread::sleep(std::time::Duration::from_millis(50));
        let (_, task) = server.request("GET", &format!("/tasks/{id}"), None, &[]);
        serde_json::from_str::<Value>(&task).unwrap()["state"] == "running"
    });
    assert!(running, "the task never started");
    let url = format!("http://{}/mcp", server.addr);
    let args = ["http", "--url", &url, "--refused", "busy"];
    client(&args, &[("LIGHTPLANNER_MCP_CALLS", "3")], "(serve --mcp, a task running)");
}
