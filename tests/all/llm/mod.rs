//! Real-model tests on SmolLM2-135M (the registry's `smollm2-135m-instruct`, pulled by the
//! README's test command and by `.ci/run`): the GGUF tokenizer against token ids recorded with
//! an independent tokenizer, deterministic greedy output, the prefix KV cache giving the logits
//! of a full prefill, and a short `lightplanner run` ending in a parsed action or a clean
//! failure. Without the model these tests fail and say how to get it.

use crate::support::repo_root;
use lightplanner::llm::LocalModel;
use lightplanner::llm::registry;
use lightplanner::llm::weights::WeightLayout;
use serde_json::Value;
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};

mod constrained;
mod finetune;
mod prefix_store;
mod serve_llm;
mod speculative;

const MODEL: &str = "smollm2-135m-instruct";

fn model_path() -> PathBuf {
    if let Some(path) = std::env::var_os("LIGHTPLANNER_TEST_MODEL") {
        return PathBuf::from(path);
    }
    registry::cached(MODEL).unwrap_or_else(|| {
        panic!(
            "the test model '{MODEL}' is not in the cache ({}); get it with: cargo run --locked -- model pull {MODEL}",
            registry::cache_dir().display()
        )
    })
}

/// One loaded model shared by the tests (loading takes a second; tests take turns).
fn model() -> std::sync::MutexGuard<'static, LocalModel> {
    static MODEL_CELL: OnceLock<Mutex<LocalModel>> = OnceLock::new();
    MODEL_CELL
        .get_or_init(|| {
            Mutex::new(
                LocalModel::load(&model_path(), MODEL, 2048, WeightLayout::Mapped).expect("the test model loads"),
            )
        })
        .lock()
        .unwrap_or_else(|e| e.into_inner())
}

#[test]
fn the_gguf_tokenizer_matches_the_recorded_reference_ids() {
    let path = repo_root().join("tests/fixtures/tokenizer/smollm2-135m-instruct.ids.json");
    let fixture: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let model = model();
    let cases = fixture["cases"].as_array().unwrap();
    assert!(cases.len() >= 4, "ASCII, JSON, Chinese and the tool prompt");
    for case in cases {
        let text = case["text"].as_str().unwrap();
        let expected: Vec<u32> = case["ids"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as u32).collect();
        let ids = model.tokenizer.encode(text).unwrap();
        assert_eq!(ids, expected, "case {}", case["name"]);
        assert_eq!(model.tokenizer.decode(&ids).unwrap(), text, "round trip of case {}", case["name"]);
    }
}

fn generate(model: &mut LocalModel, prompt: &str) -> String {
    model.clear_cache();
    model.options.max_tokens = 24;
    model.options.temperature = 0.0;
    let mut streamed = String::new();
    let reply = model.complete(prompt, None, &mut |t| streamed.push_str(t)).unwrap();
    assert_eq!(reply.text, streamed, "the stream is the reply");
    reply.text
}

const PROMPT: &str = "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n<|im_start|>user\nName three colours.<|im_end|>\n<|im_start|>assistant\n";

#[test]
fn greedy_output_is_deterministic() {
    let mut model = model();
    let first = generate(&mut model, PROMPT);
    let second = generate(&mut model, PROMPT);
    assert!(!first.is_empty());
    assert_eq!(first, second);
}

#[test]
fn seeded_sampling_repeats_with_the_same_seed() {
    let mut model = model();
    model.options.temperature = 0.9;
    model.options.top_p = Some(0.95);
    let mut run = |seed| {
        model.clear_cache();
        model.options.seed = seed;
        model.options.max_tokens = 16;
        model.complete(PROMPT, None, &mut |_| {}).unwrap().text
    };
    let (a, b) = (run(7), run(7));
    assert_eq!(a, b);
    model.options.temperature = 0.0;
    model.options.top_p = None;
}

fn max_diff(a: &candle_core::Tensor, b: &candle_core::Tensor) -> f32 {
    (a - b).unwrap().abs().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}

/// Prefill `second` after `first` (reusing their shared prefix) and from scratch.
fn cached_and_full(model: &mut LocalModel, chunk: usize) -> (candle_core::Tensor, candle_core::Tensor, usize) {
    let first = model.tokenizer.encode(&format!("{PROMPT}Red, green")).unwrap();
    let second = model.tokenizer.encode(&format!("{PROMPT}Blue, yellow and")).unwrap();
    model.options.prefill_chunk = chunk;
    model.clear_cache();
    model.prefill(&first).unwrap();
    let (cached, prefilled) = model.prefill(&second).unwrap();
    assert!(prefilled < second.len() / 2, "the shared prefix was reused ({prefilled} of {} prefilled)", second.len());
    model.clear_cache();
    let (full, _) = model.prefill(&second).unwrap();
    model.options.prefill_chunk = lightplanner::llm::GenerateOptions::default().prefill_chunk;
    (cached, full, prefilled)
}

/// Row by row (one kernel for every row) the cached and the full prefill agree to float
/// rounding: positions, masks and truncation are exact. With the default chunking, candle's
/// tiled prefill kernels and its row kernels round differently (measured up to ~0.6 in a logit
/// of magnitude ~22 on this model), so there the check is the same next token and a bound.
#[test]
fn the_prefix_cache_gives_the_logits_of_a_full_prefill() {
    let mut model = model();
    let (cached, full, _) = cached_and_full(&mut model, 1);
    let diff = max_diff(&cached, &full);
    assert!(diff < 1e-3, "row by row, logits differ by {diff}");
    let (cached, full, _) = cached_and_full(&mut model, 256);
    let argmax = |t: &candle_core::Tensor| t.argmax(0).unwrap().to_scalar::<u32>().unwrap();
    assert_eq!(argmax(&cached), argmax(&full), "the cached prefill changes the next token");
    let diff = max_diff(&cached, &full);
    assert!(diff < 1.5, "chunked, logits differ by {diff}");
}

/// The mapped weights (the GGUF blocks multiplied in place) give the logits of candle's own
/// `QMatMul` path with its repacked copies, for a prefill and for single decode steps.
#[test]
fn mapped_weights_give_the_logits_of_candles_qmatmul() {
    let mut repacked = LocalModel::load(&model_path(), MODEL, 2048, WeightLayout::Repacked).unwrap();
    let mut mapped = model();
    let tokens = mapped.tokenizer.encode(PROMPT).unwrap();
    for model in [&mut *mapped, &mut repacked] {
        model.clear_cache();
        model.options.prefill_chunk = 256;
    }
    let (a, _) = mapped.prefill(&tokens).unwrap();
    let (b, _) = repacked.prefill(&tokens).unwrap();
    let scale = b.abs().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
    let diff = max_diff(&a, &b);
    assert!(diff < 0.05 * scale, "prefill logits differ by {diff} (largest {scale})");
    let next = lightplanner::llm::forward::argmax(&b).unwrap();
    assert_eq!(lightplanner::llm::forward::argmax(&a).unwrap(), next, "the next token differs");
    let (a, b) = (mapped.step(next).unwrap(), repacked.step(next).unwrap());
    let diff = max_diff(&a, &b);
    assert!(diff < 0.05 * scale, "decode logits differ by {diff} (largest {scale})");
}

/// `lightplanner run --task pick-largest-block --json --model <the test model> ARGS` with a
/// trace; its stdout (the summary) and the trace's events. The run must end cleanly (0 or 1).
fn run_traced(args: &[&str]) -> (String, Vec<Value>) {
    run_traced_on(&format!("gguf:{}", model_path().display()), args)
}

/// [`run_traced`] with another `--model` spec (an `openai:` endpoint serving the test model).
fn run_traced_on(model: &str, args: &[&str]) -> (String, Vec<Value>) {
    let dir = tempfile::tempdir().unwrap();
    let trace = dir.path().join("run.jsonl");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_lightplanner"))
        .args(["run", "--task", "pick-largest-block", "--json"])
        .args(args)
        .args(["--model", model])
        .arg("--trace")
        .arg(&trace)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(matches!(output.status.code(), Some(0 | 1)), "{stdout}\n{}", String::from_utf8_lossy(&output.stderr));
    let events = std::fs::read_to_string(&trace).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    (stdout, events)
}

#[test]
fn an_unconstrained_run_ends_in_a_parsed_action_or_a_clean_failure() {
    let (stdout, events) = run_traced(&["--max-steps", "2", "--max-tokens", "64", "--constrain", "off"]);
    let summary: Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    assert!(summary["steps"].as_u64().unwrap() >= 1, "{summary}");
    let actions: Vec<&Value> = events.iter().filter(|e| e["event"] == "action").collect();
    assert!(!actions.is_empty(), "no step was parsed");
    for a in actions {
        assert!(a["action"].is_object() || a["parse_error"].is_object(), "{a}");
    }
}

/// The replies of a run, in order.
fn replies(events: &[Value]) -> Vec<String> {
    events.iter().filter(|e| e["event"] == "model_output").map(|e| e["text"].as_str().unwrap().to_string()).collect()
}

#[test]
fn greedy_replies_are_the_same_at_any_thread_count() {
    // Each run its own process (the thread count is fixed per process), its prompts prefilled
    // afresh; plain decoding and prompt lookup alike.
    let run = |threads: &str, draft: &str| {
        let args = ["--max-steps", "3", "--threads", threads, "--draft", draft, "--prefix-cache", "off"];
        replies(&run_traced(&args).1)
    };
    let one = run("1", "off");
    assert!(!one.is_empty(), "the run wrote no reply");
    for (threads, draft) in [("2", "off"), ("2", "lookup")] {
        assert_eq!(run(threads, draft), one, "--threads {threads} --draft {draft} against --threads 1 --draft off");
    }
}

/// A local stand-in for the Hugging Face hub serving `body` as every file, the way the hub's
/// `resolve` endpoint does for hf-hub: a `Range: bytes=0-0` probe answered with the ETag, the
/// commit and the size, then ranged GETs. Answers `connections` connections; returns its URL.
fn mock_hub(body: Vec<u8>, connections: usize) -> String {
    use std::io::{BufRead, BufReader, Write};
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        for stream in listener.incoming().take(connections) {
            let mut stream = stream.unwrap();
            let mut reader = BufReader::new(stream.try_clone().unwrap());
            let (mut line, mut range) = (String::new(), None);
            while reader.read_line(&mut line).unwrap() > 2 {
                if let Some(value) = line.to_ascii_lowercase().strip_prefix("range: bytes=") {
                    let (from, to) = value.trim().split_once('-').unwrap();
                    let from: usize = from.parse().unwrap();
                    let to = to.parse::<usize>().map_or(body.len(), |to| to + 1).min(body.len());
                    range = Some((from, to));
                }
                line.clear();
            }
            let (from, to) = range.unwrap_or((0, body.len()));
            let head = format!(
                "HTTP/1.1 206 Partial Content\r\nContent-Length: {}\r\nContent-Range: bytes {from}-{}/{}\r\n\
                 ETag: \"tiny-etag\"\r\nX-Repo-Commit: 0123456789abcdef\r\nConnection: close\r\n\r\n",
                to - from,
                to.saturating_sub(1),
                body.len()
            );
            let _ = stream.write_all(head.as_bytes()).and_then(|_| stream.write_all(&body[from..to]));
        }
    });
    url
}

fn entry(bytes: &[u8], sha256: &str) -> registry::Entry {
    registry::Entry {
        description: "test".into(),
        file: "tiny.gguf".into(),
        bytes: bytes.len() as u64,
        sha256: sha256.into(),
        hf: Some(registry::HubSource { repo: "test/tiny".into(), file: "tiny.gguf".into() }),
        pypi: Vec::new(),
        dialect: registry::Dialect::Native,
        examples: None,
    }
}

#[test]
fn pull_fetches_from_the_hub_verifies_and_then_serves_the_cache() {
    let body = b"not really a model, but 40 bytes of it!!".to_vec();
    let sha = lightplanner::shared::sha256_hex(&body);
    let dir = tempfile::tempdir().unwrap();
    let url = mock_hub(body.clone(), 2);
    let path = registry::pull_into(dir.path(), "tiny", &entry(&body, &sha), &url, &mut registry::Silent).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), body);
    // The second pull is the cache's: the mock has stopped serving.
    let again = registry::pull_into(dir.path(), "tiny", &entry(&body, &sha), &url, &mut registry::Silent).unwrap();
    assert_eq!(again, path);
}

#[test]
fn pull_refuses_a_wrong_hash_and_says_what_each_source_did() {
    let body = b"forty bytes of something else entirely..".to_vec();
    let dir = tempfile::tempdir().unwrap();
    let url = mock_hub(body.clone(), 2);
    let wrong = "0".repeat(64);
    let err = registry::pull_into(dir.path(), "tiny", &entry(&body, &wrong), &url, &mut registry::Silent).unwrap_err();
    let text = err.to_string();
    assert!(text.contains("cache:") && text.contains("hub:") && text.contains("pypi:"), "{text}");
    assert!(text.contains("expected 0000"), "{text}");
    assert!(!dir.path().join("tiny.gguf").exists(), "a bad download must not enter the cache");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "no partial files left");
}
