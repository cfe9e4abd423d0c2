//! The hardening findings of docs/reliability.md rows 15-26, each as the probe that found it:
//! a server path, a half-sent request, a cross-site POST, a pack path leading out, a profile
//! past its bounds, a FIFO, an oversized input, a closed pipe, a full disk, a task file `check`
//! did not know. Limits are tested as limits (one past the cap is refused), never by timing.

use super::{Server, bin, json_lines, repo_root, run};
use serde_json::{Value, json};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

/// One raw HTTP/1.1 request text to `server`: (status, body).
fn raw(server: &Server, request: &str) -> (u16, String) {
    let mut stream = TcpStream::connect(&server.addr).unwrap();
    stream.write_all(request.as_bytes()).unwrap();
    let mut reply = String::new();
    stream.read_to_string(&mut reply).unwrap();
    let status = reply.split(' ').nth(1).and_then(|s| s.parse().ok()).unwrap_or(0);
    let body = reply.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default();
    (status, body)
}

fn post(server: &Server, path: &str, headers: &str, body: &str) -> (u16, String) {
    raw(
        server,
        &format!(
            "POST {path} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n{headers}Content-Length: {}\r\n\r\n{body}",
            server.addr,
            body.len()
        ),
    )
}

fn submit(server: &Server, task: Value) -> (u16, String) {
    server.request("POST", "/tasks", Some(&json!({"task": task}).to_string()), &[])
}

/// The end item of task `id`'s event stream (read to its end).
fn end_of(server: &Server, id: u64) -> Value {
    let (_, stream) = server.request("GET", &format!("/tasks/{id}/events"), None, &[]);
    let last = stream.lines().filter_map(|l| l.strip_prefix("data: ")).next_back().unwrap_or("null");
    serde_json::from_str(last).unwrap()
}

fn shipped_task(name: &str) -> Value {
    serde_json::from_str(&std::fs::read_to_string(repo_root().join(format!("tasks/{name}.json"))).unwrap()).unwrap()
}

#[test]
fn serve_takes_shipped_names_and_inline_tasks_never_server_paths() {
    let server = Server::start(&[]);
    for path in ["/etc/shadow", "/etc/passwd", "../tasks/stack-red-on-blue.json", "/dev/zero"] {
        let (status, body) = submit(&server, json!(path));
        assert_eq!(status, 400, "{path}: {body}");
        assert!(body.contains("is a path") && body.contains("--task-dir"), "{path}: {body}");
        assert!(
            !body.contains("JSON:") && !body.contains("No such file"),
            "the reply says something of {path}: {body}"
        );
    }
    let mut inline = shipped_task("stack-red-on-blue");
    inline["name"] = json!("my-stack");
    let (status, body) = submit(&server, inline.clone());
    assert_eq!(status, 202, "{body}");
    let id = serde_json::from_str::<Value>(&body).unwrap()["id"].as_u64().unwrap();
    assert_eq!(end_of(&server, id)["summary"]["success"], true);
    inline["scene"] = json!("/etc/passwd");
    let (status, body) = submit(&server, inline);
    assert!(status == 400 && body.contains("is a path"), "{status} {body}");
}

#[test]
fn serve_reads_a_task_folder_only_inside_it_and_only_regular_files() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("tasks");
    std::fs::create_dir(&folder).unwrap();
    let mut mine = shipped_task("stack-red-on-blue");
    mine["name"] = json!("mine");
    std::fs::write(folder.join("mine.json"), mine.to_string()).unwrap();
    std::os::unix::fs::symlink("/etc/passwd", folder.join("passwd.json")).unwrap();
    let fifo = folder.join("fifo.json");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let server = Server::start(&["--task-dir", folder.to_str().unwrap()]);
    // A FIFO would have blocked the reading thread and with it every endpoint.
    let (status, body) = submit(&server, json!("fifo.json"));
    assert!(status == 400 && body.contains("not a regular file"), "{status} {body}");
    let (status, body) = submit(&server, json!("passwd.json"));
    assert!(status == 400 && body.contains("outside the task folder"), "{status} {body}");
    let (status, body) = submit(&server, json!("../tasks/mine.json"));
    assert!(status == 400 && body.contains("without '..'"), "{status} {body}");
    let (status, body) = submit(&server, json!("mine.json"));
    assert_eq!(status, 202, "{body}");
    let id = serde_json::from_str::<Value>(&body).unwrap()["id"].as_u64().unwrap();
    assert_eq!(end_of(&server, id)["summary"]["success"], true);
    let (status, _) = server.request("GET", "/health", None, &[]);
    assert_eq!(status, 200);
}

#[test]
fn serve_closes_a_half_sent_request_and_connections_past_its_cap() {
    let server = Server::start(&["--max-connections", "3", "--header-timeout", "0.5"]);
    let mut half = TcpStream::connect(&server.addr).unwrap();
    half.write_all(b"GET /health HTTP/1.1\r\nHost: 127.0.0.1").unwrap();
    half.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let mut byte = [0u8; 64];
    // Closed by the server (0 bytes, or a short error reply then the close), not held.
    let closed = match half.read(&mut byte) {
        Ok(_) => true,
        Err(e) => !matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut),
    };
    assert!(closed, "a connection that never finished its headers was held for a minute");
    drop(half);
    std::thread::sleep(Duration::from_millis(200));
    let held: Vec<TcpStream> = (0..3).map(|_| TcpStream::connect(&server.addr).unwrap()).collect();
    std::thread::sleep(Duration::from_millis(200));
    let mut fourth = TcpStream::connect(&server.addr).unwrap();
    fourth.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    assert_eq!(fourth.read(&mut byte).unwrap_or(0), 0, "a connection past the cap of 3 was served");
    drop(held);
    std::thread::sleep(Duration::from_millis(300));
    let (status, _) = server.request("GET", "/health", None, &[]);
    assert_eq!(status, 200, "the server did not take connections again");
}

#[test]
fn serve_refuses_cross_site_posts_and_stop_without_a_json_body() {
    let server = Server::start(&[]);
    let (status, body) = post(&server, "/stop", "Content-Type: text/plain\r\n", "{}");
    assert_eq!(status, 415, "{body}");
    let (status, body) = post(&server, "/stop", "", "");
    assert_eq!(status, 415, "{body}");
    let json = "Content-Type: application/json\r\n";
    let (status, body) = post(&server, "/stop", &format!("{json}Origin: http://evil.example\r\n"), "{}");
    assert_eq!(status, 403, "{body}");
    let (status, body) = post(&server, "/stop", &format!("{json}Sec-Fetch-Site: cross-site\r\n"), "{}");
    assert_eq!(status, 403, "{body}");
    let (status, body) = post(&server, "/stop", json, "");
    assert_eq!(status, 400, "{body}");
    let same = format!("{json}Origin: http://{}\r\n", server.addr);
    let (status, body) = post(&server, "/stop", &same, "{}");
    assert!(status == 200 && body.contains("\"stopped\":0"), "{status} {body}");
}

#[test]
fn serve_keeps_a_bounded_history_and_every_trace_on_disk() {
    let traces = tempfile::tempdir().unwrap();
    let server = Server::start(&["--history", "2", "--trace-dir", traces.path().to_str().unwrap()]);
    let mut ids = Vec::new();
    for _ in 0..4 {
        let (status, body) = submit(&server, json!("stack-red-on-blue"));
        assert_eq!(status, 202, "{body}");
        ids.push(serde_json::from_str::<Value>(&body).unwrap()["id"].as_u64().unwrap());
    }
    assert_eq!(end_of(&server, ids[3])["summary"]["success"], true);
    let (_, list) = server.request("GET", "/tasks", None, &[]);
    let kept: Vec<u64> = serde_json::from_str::<Value>(&list)
        .unwrap()
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["id"].as_u64().unwrap())
        .collect();
    assert_eq!(kept, ids[2..], "{list}");
    let (status, _) = server.request("GET", &format!("/tasks/{}", ids[0]), None, &[]);
    assert_eq!(status, 404);
    let mut files: Vec<_> = std::fs::read_dir(traces.path()).unwrap().flatten().map(|e| e.path()).collect();
    files.sort();
    assert_eq!(files.len(), 4, "{files:?}");
    for file in files {
        let events = lightplanner::trace::read(&file).unwrap();
        assert!(matches!(events.last(), Some(lightplanner::trace::Event::End { .. })), "{}", file.display());
    }
}

/// A catalog in a temp folder holding the tabletop pack and the skill schemas.
fn catalog() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let pack = dir.path().join("plugins/tabletop");
    std::fs::create_dir_all(&pack).unwrap();
    std::fs::copy(repo_root().join("plugins/tabletop/pack.toml"), pack.join("pack.toml")).unwrap();
    super::copy_tree(&repo_root().join("schemas"), &dir.path().join("schemas"));
    dir
}

fn point_pick_schema_at(catalog: &Path, to: &str) {
    let manifest = catalog.join("plugins/tabletop/pack.toml");
    let text = std::fs::read_to_string(&manifest).unwrap();
    let edited = text.replace("\"../../schemas/skills/pick.json\"", &format!("\"{to}\""));
    assert_ne!(text, edited);
    std::fs::write(manifest, edited).unwrap();
}

#[test]
fn check_bless_writes_no_file_outside_the_pack_or_its_catalog() {
    let outside = tempfile::tempdir().unwrap();
    let target = outside.path().join("escape.json");
    let dir = catalog();
    let (code, _, err) = run(bin().args(["check", "plugins/tabletop"]).current_dir(dir.path()));
    assert_eq!(code, 0, "the copied catalog does not pass: {err}");
    // Both temp folders are in the same parent, so this `../` path names `target` exactly.
    let relative_out = format!("../../../{}/escape.json", outside.path().file_name().unwrap().to_string_lossy());
    for (to, reason) in [
        (target.to_str().unwrap(), "absolute paths are refused"),
        (relative_out.as_str(), "leads outside"),
        ("link.json", "leads outside"),
    ] {
        let dir = catalog();
        let pack = dir.path().join("plugins/tabletop");
        std::os::unix::fs::symlink(&target, pack.join("link.json")).unwrap();
        point_pick_schema_at(dir.path(), to);
        let (code, out, err) = run(bin().args(["check", "--bless", pack.to_str().unwrap()]));
        assert_eq!(code, 1, "{to}: {out}{err}");
        assert!(out.contains("skills.pick.schema") && out.contains(reason), "{to}: {out}{err}");
        assert!(!target.exists(), "{to}: check --bless wrote {}", target.display());
    }
}

fn profile_with(edit: impl Fn(&str) -> String) -> tempfile::NamedTempFile {
    let text = std::fs::read_to_string(repo_root().join("robots/ur3-tabletop.toml")).unwrap();
    let edited = edit(&text);
    assert_ne!(text, edited);
    let file = tempfile::Builder::new().suffix(".toml").tempfile().unwrap();
    std::fs::write(file.path(), edited).unwrap();
    file
}

#[test]
fn every_load_of_a_profile_applies_its_bounds() {
    // (the line's key, its new value, what the refusal must name)
    let cases = [
        ("fuel", "0", "/limits/fuel"),
        ("timeout_ms", "0", "/limits/timeout_ms"),
        ("memory_mib", "17592186044416", "/limits/memory_mib"),
        ("backend_timeout_ms", "9223372036854775807", "/limits/backend_timeout_ms"),
        ("x", "[0.05, 0.50, 0.7]", "/safety/x"),
        ("reach", "1e308", "/safety/reach"),
        ("max_speed", "1e308", "/safety/max_speed"),
        ("x", "[0.05, 0.90]", "past the arm's reach"),
    ];
    for (key, value, named) in cases {
        let profile = profile_with(|text| {
            let prefix = format!("{key} =");
            let lines: Vec<String> = text
                .lines()
                .map(|l| if l.starts_with(&prefix) { format!("{key} = {value}") } else { l.to_string() })
                .collect();
            lines.join("\n")
        });
        let path = profile.path().to_str().unwrap();
        for command in [vec!["skills", "--robot", path], vec!["call", "--robot", path, "taskFinish", "{}"]] {
            let (code, out, err) = run(bin().args(&command));
            assert_eq!(code, 2, "{command:?} ran on a profile past its bounds ({named}): {out}{err}");
            assert!(err.contains(named), "{command:?}: {err}");
        }
        let (code, out, _) = run(bin().args(["check", path]));
        assert!(code == 1 && out.contains(named), "check: {out}");
    }
}

#[test]
fn a_built_in_profile_never_loads_a_component_from_the_current_folder() {
    let here = tempfile::tempdir().unwrap();
    let planted = here.path().join("plugins/push/build");
    std::fs::create_dir_all(&planted).unwrap();
    std::fs::write(planted.join("push.wasm"), b"\0asm planted by someone else").unwrap();
    let (code, out, err) = run(bin().args(["skills", "--robot", "ur3-extended"]).current_dir(here.path()));
    assert!(!err.contains("not a loadable WebAssembly component"), "the planted file was read: {err}");
    assert!(!err.contains(&here.path().display().to_string()), "{err}");
    if code == 0 {
        assert!(out.contains("\"push\""), "{out}");
    } else {
        // Not built in this checkout: the error names the checkout's file, never the planted one.
        assert!(err.contains(&repo_root().join("plugins/push/build/push.wasm").display().to_string()), "{err}");
    }
}

/// Run `cmd` to its end within a minute, or fail (a FIFO read blocks for ever).
fn finishes(cmd: &mut Command) -> (i32, String, String) {
    let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    for _ in 0..600 {
        if child.try_wait().unwrap().is_some() {
            let out = child.wait_with_output().unwrap();
            return (
                out.status.code().unwrap_or(-1),
                String::from_utf8_lossy(&out.stdout).into(),
                String::from_utf8_lossy(&out.stderr).into(),
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = child.kill();
    panic!("{cmd:?} did not finish within a minute");
}

#[test]
fn a_component_path_that_is_a_fifo_or_a_device_is_refused_unread() {
    let dir = tempfile::tempdir().unwrap();
    let pack = dir.path().join("push");
    super::copy_tree(&repo_root().join("plugins/push"), &pack);
    std::fs::copy(repo_root().join("schemas/skills/push.json"), pack.join("push.json")).unwrap();
    let manifest = pack.join("pack.toml");
    let text = std::fs::read_to_string(&manifest).unwrap().replace("../../schemas/skills/push.json", "push.json");
    std::fs::write(&manifest, &text).unwrap();
    std::fs::create_dir_all(pack.join("build")).unwrap();
    let _ = std::fs::remove_file(pack.join("build/push.wasm"));
    assert!(Command::new("mkfifo").arg(pack.join("build/push.wasm")).status().unwrap().success());
    let (code, out, _) = finishes(bin().args(["check", manifest.to_str().unwrap()]));
    assert!(code == 1 && out.contains("not a regular file"), "{out}");
    std::os::unix::fs::symlink("/dev/zero", pack.join("build/zero.wasm")).unwrap();
    std::fs::write(&manifest, text.replace("build/push.wasm", "build/zero.wasm")).unwrap();
    let (code, out, _) = finishes(bin().args(["check", manifest.to_str().unwrap()]));
    assert!(code == 1 && out.contains("component.path") && out.contains("leads outside"), "{out}");
}

#[test]
fn an_oversized_argument_is_refused_with_a_short_reason() {
    let object = "x".repeat(100_000);
    let args = json!({"object": object, "box": [100, 20, 205, 125]}).to_string();
    let (code, out, err) = run(bin().args(["call", "--robot", "ur3-tabletop", "pick", &args]));
    assert_eq!(code, 1, "{err}");
    assert!(out.len() < 2_000, "the report is {} bytes", out.len());
    let lines = json_lines(&out);
    assert_eq!(lines[0]["cause"], "invalid-args");
    assert!(lines[0]["feedback"].as_str().unwrap().contains("a string of 100000 characters"), "{out}");
    let reply =
        format!("[action]{{\"name\": \"pick\", \"arguments\": {{\"object\": \"{}\"}}}}[/action]", "y".repeat(40_000));
    assert_eq!(lightplanner::action::parse(&reply), Err(lightplanner::action::ParseError::TooLong(reply.len())));
}

#[test]
fn a_closed_stdout_ends_quietly_and_a_full_disk_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("scene.png");
    let png = png.to_str().unwrap();
    let commands: [&[&str]; 4] = [
        &["tasks"],
        &["run", "--model", "scripted", "--task", "stack-red-on-blue", "--json"],
        &["skills"],
        &["render", "--scene", "blocks-basic", "--output", png, "--json"],
    ];
    for args in commands {
        let mut child = bin().args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert_eq!(out.status.code(), Some(0), "{args:?}: {err}");
        let full = std::fs::OpenOptions::new().write(true).open("/dev/full").unwrap();
        let out = bin().args(args).stdout(full).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains("cannot write to standard output") && err.contains("No space left"), "{args:?}: {err}");
    }
}

#[test]
fn a_trace_write_failure_stops_the_run_after_homing_and_the_trace_stays_readable() {
    let dir = tempfile::tempdir().unwrap();
    let trace = dir.path().join("t.jsonl");
    // A file-size limit of 4 KiB (ulimit counts 1024-byte blocks) with SIGXFSZ ignored: the
    // write past it fails with EFBIG, as on a full disk, a few events into the run.
    let script = format!(
        "trap '' XFSZ; ulimit -f 4; exec \"$0\" run --model scripted --task stack-red-on-blue --trace {}",
        trace.display()
    );
    let out = Command::new("bash").args(["-c", &script, env!("CARGO_BIN_EXE_lightplanner")]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("cannot write the trace") && err.contains("the arm went home"), "{err}");
    let events = lightplanner::trace::read(&trace).unwrap_or_else(|e| panic!("the trace is torn: {e}"));
    assert!(events.len() >= 3, "{events:?}");
    assert!(std::fs::read_to_string(&trace).unwrap().ends_with('\n'));
}

#[test]
fn check_validates_task_folders_tasks_and_scenes() {
    let (code, out, err) = run(bin().args(["check", "tasks"]).current_dir(repo_root()));
    assert_eq!(code, 0, "{out}{err}");
    assert!(err.contains("files: ok") && err.contains("skipped tasks/bank/bank.json"), "{err}");
    let dir = tempfile::tempdir().unwrap();
    let mut task = shipped_task("stack-red-on-blue");
    task["name"] = json!("mine");
    task["plan"][1]["target"] = json!("purple_block");
    std::fs::write(dir.path().join("mine.json"), task.to_string()).unwrap();
    let mut early = shipped_task("stack-red-on-blue");
    early["name"] = json!("early");
    early["plan"].as_array_mut().unwrap().remove(0);
    std::fs::write(dir.path().join("early.json"), early.to_string()).unwrap();
    let mut scene: Value =
        serde_json::from_str(&std::fs::read_to_string(repo_root().join("tasks/scenes/blocks-basic.json")).unwrap())
            .unwrap();
    scene["objects"][0]["category"] = json!("dragon");
    std::fs::write(dir.path().join("scene.json"), scene.to_string()).unwrap();
    let (code, out, err) = run(bin().args(["check", dir.path().to_str().unwrap()]));
    assert_eq!(code, 1, "{out}{err}");
    assert!(out.contains("mine.json: plan[1].target") && out.contains("purple_block"), "{out}");
    assert!(out.contains("early.json") && out.contains("no earlier detection step"), "{out}");
    assert!(out.contains("scene.json") && out.contains("/objects/0/category"), "{out}");
    assert!(err.contains("checked 3 files"), "{err}");
}
