//! The OpenAI-compatible backend against an in-process mock server: streaming and not,
//! tool calls, an error status, a retried 5xx, a timeout.

use lightplanner::action as parse;
use lightplanner::model::chat::Message;
use lightplanner::model::openai::{OpenAiModel, OpenAiOptions};
use lightplanner::model::{Model, ModelError, Request};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// What the mock answers to each successive request.
#[derive(Clone)]
pub(crate) enum Answer {
    Json(String),
    Stream(Vec<String>),
    Status(u16),
    Sleep(Duration),
}

/// Serve `answers` in order on a local port; returns the base URL and the request bodies seen.
pub(crate) fn serve(answers: Vec<Answer>) -> (String, Arc<Mutex<Vec<String>>>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}/v1", listener.local_addr().unwrap());
    let seen = Arc::new(Mutex::new(Vec::new()));
    let log = seen.clone();
    std::thread::spawn(move || {
        for (answer, stream) in answers.into_iter().zip(listener.incoming()) {
            let mut stream = stream.unwrap();
            let mut reader = BufReader::new(stream.try_clone().unwrap());
            let mut length = 0;
            loop {
                let mut line = String::new();
                reader.read_line(&mut line).unwrap();
                if line == "\r\n" || line.is_empty() {
                    break;
                }
                if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
                    length = v.trim().parse().unwrap();
                }
            }
            let mut body = vec![0; length];
            reader.read_exact(&mut body).unwrap();
            log.lock().unwrap().push(String::from_utf8(body).unwrap());
            let response = match answer {
                Answer::Json(body) => format!(
                    "HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                    body.len()
                ),
                Answer::Stream(chunks) => {
                    let mut body = String::new();
                    for c in chunks {
                        body.push_str(&format!("data: {c}\n\n"));
                    }
                    body.push_str("data: [DONE]\n\n");
                    format!(
                        "HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                        body.len()
                    )
                }
                Answer::Status(code) => {
                    let body = "{\"error\": {\"message\": \"bad things\"}}";
                    format!("HTTP/1.1 {code} Oops\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}", body.len())
                }
                Answer::Sleep(d) => {
                    std::thread::sleep(d);
                    String::new()
                }
            };
            let _ = stream.write_all(response.as_bytes());
        }
    });
    (url, seen)
}

fn ask(model: &mut OpenAiModel) -> (Result<String, ModelError>, String) {
    let messages = [Message::new("system", "sys"), Message::new("user", "Task goal: x")];
    let tools =
        [serde_json::json!({"type": "function", "function": {"name": "taskFinish", "parameters": {"type": "object"}}})];
    let request = Request {
        step: 1,
        purpose: Default::default(),
        messages: &messages,
        tools: &tools,
        rendered: "",
        history: &[],
        grammar: None,
        choices: None,
    };
    let mut streamed = String::new();
    let reply = model.generate(&request, &mut |t| streamed.push_str(t)).map(|r| r.text);
    (reply, streamed)
}

fn options(stream: bool) -> OpenAiOptions {
    OpenAiOptions { stream, timeout: Duration::from_millis(1500), retries: 1, ..OpenAiOptions::default() }
}

#[test]
fn non_streaming_content_and_request_shape() {
    let body = r#"{"choices":[{"message":{"role":"assistant","content":"Feedback: none.\n[action]{\"name\": \"taskFinish\", \"arguments\": {}}[/action]"}}]}"#;
    let (url, seen) = serve(vec![Answer::Json(body.into())]);
    let mut model = OpenAiModel::new(&url, Some("qwen".into()), options(false));
    let (reply, _) = ask(&mut model);
    assert_eq!(parse::parse(&reply.unwrap()).unwrap().name, "taskFinish");
    let sent: serde_json::Value = serde_json::from_str(&seen.lock().unwrap()[0]).unwrap();
    assert_eq!(sent["model"], "qwen");
    assert_eq!(sent["stream"], false);
    assert_eq!(sent["tools"][0]["function"]["name"], "taskFinish");
    assert_eq!(sent["messages"][1]["content"], "Task goal: x");
}

#[test]
fn a_block_cut_at_a_stop_text_is_closed_and_one_cut_by_the_token_budget_is_not() {
    // The endpoint leaves the stop text "[/action]" out; a reply cut by max_tokens must stay
    // as open as a local run's (SmolLM2 ended a reply at "[action]{" on its 64th token).
    let answer = |reason: &str| {
        format!(
            r#"{{"choices":[{{"message":{{"role":"assistant","content":"Feedback: none.\n[action]{{\"name\": \"taskFinish\", \"arguments\": {{}}}}"}},"finish_reason":"{reason}"}}]}}"#
        )
    };
    let (url, _) = serve(vec![Answer::Json(answer("stop")), Answer::Json(answer("length"))]);
    let mut model = OpenAiModel::new(&url, None, options(false));
    let (stopped, _) = ask(&mut model);
    assert!(stopped.as_ref().unwrap().ends_with("}}[/action]"), "{stopped:?}");
    let (cut, _) = ask(&mut model);
    assert!(cut.as_ref().unwrap().ends_with("{}}"), "{cut:?}");
}

#[test]
fn streaming_content_arrives_token_by_token() {
    let chunks =
        ["Feedback: ", "none.\\n[action]{\\\"name\\\": \\\"taskFinish\\\", ", "\\\"arguments\\\": {}}[/action]"]
            .iter()
            .map(|c| format!(r#"{{"choices":[{{"delta":{{"content":"{c}"}}}}]}}"#))
            .collect();
    let (url, _) = serve(vec![Answer::Stream(chunks)]);
    let mut model = OpenAiModel::new(&url, None, options(true));
    let (reply, streamed) = ask(&mut model);
    let reply = reply.unwrap();
    assert_eq!(reply, streamed);
    assert_eq!(parse::parse(&reply).unwrap().name, "taskFinish");
}

#[test]
fn streamed_tool_call_fragments_become_one_action() {
    let chunks = vec![
        r#"{"choices":[{"delta":{"tool_calls":[{"index":0,"function":{"name":"pick","arguments":"{\"object\": \"red"}}]}}]}"#.to_string(),
        r#"{"choices":[{"delta":{"tool_calls":[{"index":0,"function":{"arguments":" block\", \"box\": [1, 2, 3, 4]}"}}]}}]}"#.to_string(),
    ];
    let (url, _) = serve(vec![Answer::Stream(chunks)]);
    let mut model = OpenAiModel::new(&url, None, options(true));
    let action = parse::parse(&ask(&mut model).0.unwrap()).unwrap();
    assert_eq!(action.name, "pick");
    assert_eq!(action.arguments, serde_json::json!({"object": "red block", "box": [1, 2, 3, 4]}));
}

#[test]
fn an_error_status_is_reported_not_retried() {
    let (url, seen) = serve(vec![Answer::Status(400), Answer::Status(400)]);
    let mut model = OpenAiModel::new(&url, None, options(false));
    let err = ask(&mut model).0.unwrap_err().to_string();
    assert!(err.contains("HTTP 400") && err.contains("bad things"), "{err}");
    assert_eq!(seen.lock().unwrap().len(), 1);
}

#[test]
fn a_server_error_is_retried() {
    let body =
        r#"{"choices":[{"message":{"content":"[action]{\"name\": \"taskFinish\", \"arguments\": {}}[/action]"}}]}"#;
    let (url, seen) = serve(vec![Answer::Status(503), Answer::Json(body.into())]);
    let mut model = OpenAiModel::new(&url, None, options(false));
    assert!(ask(&mut model).0.is_ok());
    assert_eq!(seen.lock().unwrap().len(), 2);
}

#[test]
fn a_silent_server_times_out() {
    let (url, _) = serve(vec![Answer::Sleep(Duration::from_secs(4)), Answer::Sleep(Duration::from_secs(4))]);
    let mut model = OpenAiModel::new(&url, None, options(false));
    let started = std::time::Instant::now();
    let err = ask(&mut model).0.unwrap_err().to_string();
    assert!(started.elapsed() < Duration::from_secs(6), "took {:?}", started.elapsed());
    assert!(err.to_lowercase().contains("time"), "{err}");
}
