//! `lightplanner serve-llm` serving SmolLM2-135M, driven by clients that are not ours: the
//! official OpenAI Python client (`tests/clients/openai_client.py`, its packages pinned in
//! `tests/clients/requirements.txt` and installed by the README's test command), and the
//! planner over `openai:`, whose greedy replies must equal a local run's. Without Python, the
//! packages or the model these tests fail and say what is missing.

use super::{model_path, run_traced, run_traced_on};
use crate::support::{Listening, bin, repo_root, spawn_listening};
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::process::Stdio;
use std::sync::{Arc, Mutex};

/// A `serve-llm` process on a free loopback port, killed when dropped.
struct Server {
    _process: Listening,
    /// `http://127.0.0.1:PORT/v1`.
    url: String,
    /// The name it serves the model under.
    model: String,
    /// What it wrote to stderr (for a failure's message).
    log: Arc<Mutex<String>>,
}

impl Server {
    fn start() -> Self {
        let mut cmd = bin();
        cmd.args([
            "serve-llm",
            "--addr",
            "127.0.0.1:0",
            "--prefix-cache",
            "off",
            "--context",
            "4096",
            "--threads",
            "2",
        ])
        .arg("--model")
        .arg(format!("gguf:{}", model_path().display()))
        .stdout(Stdio::null());
        let process = spawn_listening(cmd, |line| {
            let (model, url) = line.strip_prefix("lightplanner serve-llm: ")?.rsplit_once(" on ")?;
            Some(format!("{model} {}", url.split_whitespace().next()?))
        });
        let (model, url) = process.found.rsplit_once(' ').map(|(m, u)| (m.to_string(), u.to_string())).unwrap();
        let log = process.log.clone();
        Self { _process: process, url, model, log }
    }
}

#[test]
fn the_official_openai_client_passes_its_checks() {
    let server = Server::start();
    let script = repo_root().join("tests/clients/openai_client.py");
    let output = std::process::Command::new("python3")
        .arg(&script)
        .env("LIGHTPLANNER_BASE_URL", &server.url)
        .env("LIGHTPLANNER_MODEL", &server.model)
        .env_remove("OPENAI_BASE_URL")
        .output()
        .unwrap_or_else(|e| {
            panic!("python3 does not run ({e}): install Python 3 and `python3 -m pip install -r tests/clients/requirements.txt`")
        });
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "{} failed (a missing package? `python3 -m pip install -r tests/clients/requirements.txt`):\n{stdout}\n{stderr}\n\
         --- serve-llm ---\n{}",
        script.display(),
        server.log.lock().unwrap()
    );
    assert!(stdout.contains("all 8 checks passed"), "{stdout}");
}

/// The replies a run's trace holds, in order.
fn replies(events: &[Value]) -> Vec<String> {
    events
        .iter()
        .filter(|e| e["event"] == "model_output" || e["event"] == "plan")
        .map(|e| e["text"].as_str().unwrap().to_string())
        .collect()
}

#[test]
fn a_planner_over_the_endpoint_replies_as_a_local_run() {
    let server = Server::start();
    // The same settings both ways; the local model's KV cache starts as empty as the server's.
    let args = [
        "--max-steps",
        "3",
        "--max-tokens",
        "64",
        "--constrain",
        "off",
        "--examples",
        "1",
        "--plan",
        "off",
        "--prefix-cache",
        "off",
        "--threads",
        "2",
    ];
    let (local_summary, local) = run_traced(&args);
    let (remote_summary, remote) = run_traced_on(&format!("openai:{}", server.url), &args);
    // OpenAI's API ends an answer where the stop text starts and leaves it out (a local run
    // keeps the whole token that completed it: "[/action]."); the client puts "[/action]" back
    // where it closed an open block, but one the model wrote with no block open (SmolLM2
    // copying "end it with [/action]." from its feedback) cannot be told from an end of text.
    let stray_close = |reply: String| match reply.find("[/action]") {
        Some(at) if !reply[..at].contains("[action]") => reply[..at].to_string(),
        Some(at) => reply[..at + "[/action]".len()].to_string(),
        None => reply,
    };
    let local_replies: Vec<String> = replies(&local).into_iter().map(stray_close).collect();
    let remote_replies = replies(&remote);
    assert!(!local_replies.is_empty(), "the local run made no step: {local_summary}");
    assert_eq!(
        remote_replies,
        local_replies,
        "over the endpoint: {remote_summary}\nlocal: {local_summary}\n--- serve-llm ---\n{}",
        server.log.lock().unwrap()
    );
    let (a, b): (Value, Value) =
        (serde_json::from_str(local_summary.trim()).unwrap(), serde_json::from_str(remote_summary.trim()).unwrap());
    assert_eq!(a["steps"], b["steps"], "the same number of steps");
    assert_eq!(a["success"], b["success"]);
}

/// `host:port` of a server URL.
fn authority(url: &str) -> &str {
    url.trim_start_matches("http://").trim_end_matches("/v1")
}

/// Send a raw HTTP/1.1 request; the open connection.
fn send(authority: &str, method: &str, path: &str, body: &str) -> std::net::TcpStream {
    use std::io::Write;
    let mut conn = std::net::TcpStream::connect(authority).unwrap();
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {authority}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\
         Connection: close\r\n\r\n",
        body.len()
    );
    conn.write_all(head.as_bytes()).and_then(|_| conn.write_all(body.as_bytes())).unwrap();
    conn
}

/// The worker's request counts (`GET /health`).
fn counts(authority: &str) -> Value {
    use std::io::Read;
    let mut text = String::new();
    send(authority, "GET", "/health", "").read_to_string(&mut text).unwrap();
    let body = text.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    serde_json::from_str::<Value>(body).unwrap_or_else(|e| panic!("{e}: {text}"))["requests"].clone()
}

/// Wait until the worker has finished `n` requests one way or another; its counts.
fn settled(authority: &str, n: u64) -> Value {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    loop {
        let c = counts(authority);
        let done = ["answered", "failed", "cancelled"].iter().map(|k| c[k].as_u64().unwrap()).sum::<u64>();
        if done >= n || std::time::Instant::now() > deadline {
            return c;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

#[test]
fn a_client_that_goes_away_stops_its_decoding() {
    let server = Server::start();
    let at = authority(&server.url);
    let ask = |stream: bool| {
        serde_json::json!({
            "model": "default",
            "messages": [{"role": "user", "content": "Count from 1 to 2000, one number per line."}],
            "max_tokens": 3000, "temperature": 0, "stream": stream,
        })
        .to_string()
    };
    // Streamed: gone after the first content chunk.
    let conn = send(at, "POST", "/v1/chat/completions", &ask(true));
    let mut lines = BufReader::new(conn).lines();
    let mut contents = 0;
    while contents < 2 {
        let line = lines.next().expect("the stream goes on").unwrap();
        contents += usize::from(
            line.starts_with("data: ") && line.contains("\"content\":\"") && !line.contains("\"content\":\"\""),
        );
    }
    drop(lines);
    let c = settled(at, 1);
    assert_eq!(c["cancelled"], 1, "the streamed request was decoded to its end after its client left: {c}");
    // Whole: gone while it decodes.
    let conn = send(at, "POST", "/v1/chat/completions", &ask(false));
    std::thread::sleep(std::time::Duration::from_secs(2));
    drop(conn);
    let c = settled(at, 2);
    assert_eq!(c["cancelled"], 2, "the whole-answer request was decoded to its end after its client left: {c}");
    // And the server serves on.
    let short = r#"{"model": "default", "messages": [{"role": "user", "content": "Hi"}], "max_tokens": 4}"#;
    let mut answer = String::new();
    std::io::Read::read_to_string(&mut send(at, "POST", "/v1/chat/completions", short), &mut answer).unwrap();
    assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
    assert_eq!(settled(at, 3)["answered"], 1);
}
