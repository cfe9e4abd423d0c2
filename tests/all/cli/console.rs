//! The console `serve` shows at `/`, in a real browser: headless Chromium (Debian's `chromium`)
//! driven by Playwright (`tests/clients/console_test.py`, pinned in
//! `tests/clients/requirements.txt`), both installed by the README's test command. Without the
//! browser or the package the test fails and says what is missing. The API rules the page
//! depends on (the content security policy, the page served without the token, the data not)
//! are checked here directly.

use super::{Server, repo_copy};
use crate::support::repo_root;

const TOKEN: &str = "console-test-token";

#[test]
fn the_console_drives_a_task_in_a_real_browser() {
    let copy = repo_copy();
    let profile = copy.path().join("robots/ur3-tabletop.toml");
    let manifest = copy.path().join("plugins/tabletop/pack.toml");
    let server = Server::start(&["--robot", profile.to_str().unwrap(), "--token", TOKEN]);
    // Written where a maintainer can take it for the README (docs/console.png).
    let screenshot = std::env::var_os("LIGHTPLANNER_CONSOLE_SCREENSHOT")
        .map_or_else(|| copy.path().join("console.png"), std::path::PathBuf::from);
    let script = repo_root().join("tests/clients/console_test.py");
    let output = std::process::Command::new("python3")
        .arg(&script)
        .args(["--url", &format!("http://{}", server.addr), "--token", TOKEN])
        .arg("--manifest")
        .arg(&manifest)
        .arg("--screenshot")
        .arg(&screenshot)
        .output()
        .unwrap_or_else(|e| panic!("python3 does not run ({e}): install Python 3 and the README's test packages"));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success() && stdout.contains("checks passed"),
        "{} failed (Chromium missing? `apt-get install chromium`; Playwright missing? `python3 -m pip install -r \
         tests/clients/requirements.txt`):\n{stdout}\n{stderr}",
        script.display()
    );
    let png = std::fs::read(&screenshot).expect("the test took a screenshot mid-task");
    assert!(png.starts_with(b"\x89PNG"), "not a PNG");
}

#[test]
fn the_page_needs_no_token_and_the_data_does_and_every_answer_carries_the_policy() {
    let server = Server::start(&["--token", TOKEN]);
    for path in ["/", "/console.js", "/console.css"] {
        let (status, body) = server.request("GET", path, None, &[]);
        assert_eq!(status, 200, "{path}: {body}");
    }
    let (status, _) = server.request("GET", "/console/info", None, &[]);
    assert_eq!(status, 401, "the page's data needs the token");
    let auth = format!("Authorization: Bearer {TOKEN}");
    let (status, body) = server.request("GET", "/console/info", None, &[&auth]);
    assert_eq!(status, 200, "{body}");
    let info: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(info["robot"], "ur3-tabletop");
    assert!(info["tasks"].as_array().unwrap().iter().any(|t| t == "pick-largest-block"), "{info}");
    assert_eq!(info["models"], serde_json::json!(["scripted"]));

    // The headers, on a page and on an API answer alike.
    let raw_head = |path: &str, headers: &[&str]| {
        use std::io::{Read, Write};
        let mut stream = std::net::TcpStream::connect(&server.addr).unwrap();
        let extra: String = headers.iter().map(|h| format!("{h}\r\n")).collect();
        let request = format!("GET {path} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n{extra}\r\n", server.addr);
        stream.write_all(request.as_bytes()).unwrap();
        let mut raw = String::new();
        stream.read_to_string(&mut raw).unwrap();
        raw.split_once("\r\n\r\n").map(|(h, _)| h.to_ascii_lowercase()).unwrap_or_default()
    };
    for (path, headers) in [("/", vec![]), ("/tasks", vec![auth.as_str()])] {
        let head = raw_head(path, &headers);
        assert!(head.contains("content-security-policy: default-src 'none'; script-src 'self'"), "{path}: {head}");
        assert!(head.contains("x-content-type-options: nosniff"), "{path}: {head}");
    }

    // A page of another site cannot read or drive anything.
    let (status, _) = server.request("GET", "/tasks", None, &[&auth, "Origin: http://evil.example"]);
    assert_eq!(status, 403);
    // The other submit shapes and their errors.
    let post = |body: &str| server.request("POST", "/tasks", Some(body), &[&auth]);
    let (status, body) = post(r#"{"instruction": "Pick up the red block.", "scene": "blocks-basic"}"#);
    assert_eq!(status, 202, "{body}");
    let (status, body) = post(r#"{"instruction": "Pick up the red block."}"#);
    assert!(status == 400 && body.contains("scene"), "{status} {body}");
    let (status, body) = post(r#"{"task": "pick-largest-block", "model": "gpt-9"}"#);
    assert!(status == 400 && body.contains("not one this server was started with"), "{status} {body}");
    let (status, body) = server.request("POST", "/tasks/99/approve", Some(r#"{"accept": true}"#), &[&auth]);
    assert!(status == 409 && body.contains("no action waiting"), "{status} {body}");
    let (status, body) = server.request("GET", "/metrics", None, &[&auth]);
    assert!(status == 200 && body.contains("lightplanner_steps_total"), "{status} {body}");
}

#[test]
fn an_approval_nobody_answers_is_declined_and_an_answer_or_a_stop_is_taken() {
    use lightplanner::planner::Approval;
    use lightplanner::serve::approval::Approvals;
    use std::time::Duration;
    let approvals = std::sync::Arc::new(Approvals::default());
    assert_eq!(approvals.ask(1, 2, Duration::from_millis(50), || false), Approval::No, "no answer: declined");
    assert!(approvals.answer(1, true).is_err(), "nothing is open any more");
    assert_eq!(approvals.ask(1, 3, Duration::from_secs(60), || true), Approval::Stop, "a stop answers at once");
    let answering = approvals.clone();
    let answer = std::thread::spawn(move || {
        for _ in 0..500 {
            if let Ok(step) = answering.answer(7, true) {
                return step;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        panic!("the question never opened");
    });
    assert_eq!(approvals.ask(7, 4, Duration::from_secs(60), || false), Approval::Yes);
    assert_eq!(answer.join().unwrap(), 4, "the answer names the step it was about");
}
