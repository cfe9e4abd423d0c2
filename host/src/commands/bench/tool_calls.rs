//! `lightplanner bench tool-calls`: how well an OpenAI-compatible endpoint (our `serve-llm`, or
//! a peer such as llama.cpp's `llama-server`) calls tools. Each prompt of a JSONL file gives a
//! user message, one tool and the expected call (or none, where the tool does not fit); each is
//! sent streamed, greedy, `tool_choice` left to the endpoint (`auto`), as an application would.
//! Per reply: a parseable call of the right function whose arguments validate, the right
//! arguments, a call written only into the text (dug out of it), a text answer where none fits;
//! and the latency to the first piece and to the end.

use super::stats::{median, percentile};
use anyhow::{Context, Result, bail};
use clap::Args;
use lightplanner::model::openai::{Answer, OpenAiModel, OpenAiOptions};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Arguments of `bench tool-calls`.
#[derive(Debug, Args)]
pub struct ToolCallsArgs {
    /// The endpoint's API base, e.g. http://127.0.0.1:8081/v1.
    #[arg(long)]
    url: String,
    /// The model name sent (`default` is what serve-llm serves by that name too).
    #[arg(long, default_value = "default")]
    model: String,
    /// The prompts: JSONL, each `{"id", "tools", "user", "expect": {"name", "arguments"} | null}`.
    #[arg(long, default_value = "tests/fixtures/tool-calls/prompts.jsonl")]
    prompts: PathBuf,
    /// Only the first N prompts.
    #[arg(long)]
    limit: Option<usize>,
    /// A system message sent before every prompt (the same for all: what a prefix cache can
    /// keep across requests).
    #[arg(long)]
    system: Option<String>,
    /// Most tokens per reply.
    #[arg(long, default_value_t = 160)]
    max_tokens: u32,
    /// Seconds one request may take.
    #[arg(long, default_value_t = 300)]
    timeout: u64,
    /// A name for the endpoint in the report.
    #[arg(long, default_value = "endpoint")]
    label: String,
    /// Print the report as JSON (one object) instead of text.
    #[arg(long)]
    json: bool,
    /// Also print each prompt's outcome.
    #[arg(long)]
    per_prompt: bool,
}

/// One prompt of the file.
struct Prompt {
    id: String,
    tools: Vec<Value>,
    user: String,
    /// The expected function and arguments; `None`: no tool fits, the answer should be text.
    expect: Option<(String, Value)>,
}

fn load(path: &PathBuf) -> Result<Vec<Prompt>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("--prompts {}", path.display()))?;
    let mut prompts = Vec::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let at = || format!("{}:{}", path.display(), i + 1);
        let v: Value = serde_json::from_str(line).with_context(|| format!("{}: not JSON", at()))?;
        let tools = v["tools"].as_array().cloned().with_context(|| format!("{}: tools: a list", at()))?;
        let user = v["user"].as_str().with_context(|| format!("{}: user: a string", at()))?.to_string();
        let expect = match &v["expect"] {
            Value::Null => None,
            e => Some((
                e["name"].as_str().with_context(|| format!("{}: expect.name: a string", at()))?.to_string(),
                e["arguments"].clone(),
            )),
        };
        let id = v["id"].as_str().map_or_else(|| format!("line-{}", i + 1), str::to_string);
        prompts.push(Prompt { id, tools, user, expect });
    }
    if prompts.is_empty() {
        bail!("--prompts {}: no prompts", path.display());
    }
    Ok(prompts)
}

/// How one reply scored.
#[derive(Debug, Default, Clone, Copy)]
struct Score {
    /// A `tool_calls` entry of the expected function, parseable and valid for its schema.
    valid_call: bool,
    /// ...with the expected arguments.
    right_arguments: bool,
    /// No `tool_calls` entry, but the expected call written as JSON in the text.
    right_in_text: bool,
    /// Where no tool fits: answered in text, with no call (in `tool_calls` or in the text).
    text_answer: bool,
}

fn score(prompt: &Prompt, answer: &Answer) -> Score {
    let mut score = Score::default();
    let Some((name, expected)) = &prompt.expect else {
        // A call written into the text is a call too (what a client that digs calls out of
        // the text would make of it).
        score.text_answer = answer.calls.is_empty() && call_in_text(&answer.content).is_none();
        return score;
    };
    if let Some((called, arguments)) = answer.calls.first() {
        let parsed: Option<Value> = serde_json::from_str(arguments).ok();
        let schema =
            prompt.tools.iter().find(|t| t["function"]["name"] == *called).map(|t| &t["function"]["parameters"]);
        let valid = match (&parsed, schema) {
            (Some(value), Some(schema)) => {
                lightplanner::schema::compile(schema).is_ok_and(|v| v.iter_errors(value).next().is_none())
            }
            _ => false,
        };
        score.valid_call = valid && called == name;
        score.right_arguments = score.valid_call && parsed.as_ref().is_some_and(|a| same(expected, a));
    } else {
        score.right_in_text = call_in_text(&answer.content)
            .is_some_and(|(called, arguments)| called == *name && same(expected, &arguments));
    }
    score
}

/// Whether `actual` has every expected argument with the expected value (strings compared
/// without case or surrounding space, numbers as numbers).
fn same(expected: &Value, actual: &Value) -> bool {
    match (expected, actual) {
        (Value::Object(e), Value::Object(a)) => e.iter().all(|(k, v)| a.get(k).is_some_and(|x| same(v, x))),
        (Value::Array(e), Value::Array(a)) => e.len() == a.len() && e.iter().zip(a).all(|(x, y)| same(x, y)),
        (Value::String(e), Value::String(a)) => e.trim().eq_ignore_ascii_case(a.trim()),
        (Value::Number(e), Value::Number(a)) => {
            (e.as_f64().unwrap_or(f64::NAN) - a.as_f64().unwrap_or(f64::NAN)).abs() < 1e-9
        }
        (e, a) => e == a,
    }
}

/// The first JSON object in `text` naming a function and its arguments (`{"name", "arguments"}`
/// or `"parameters"`), as a model that writes its call as text (often in a fenced block) does.
fn call_in_text(text: &str) -> Option<(String, Value)> {
    text.match_indices('{').find_map(|(at, _)| {
        let value = serde_json::Deserializer::from_str(&text[at..]).into_iter::<Value>().next()?.ok()?;
        let name = value["name"].as_str()?.to_string();
        let arguments = [&value["arguments"], &value["parameters"]].into_iter().find(|a| a.is_object())?.clone();
        Some((name, arguments))
    })
}

/// `bench tool-calls`.
pub fn run(args: ToolCallsArgs) -> Result<ExitCode> {
    let mut prompts = load(&args.prompts)?;
    if let Some(n) = args.limit {
        prompts.truncate(n);
    }
    let options = OpenAiOptions { timeout: Duration::from_secs(args.timeout), ..OpenAiOptions::default() };
    let endpoint = OpenAiModel::new(args.url.trim_end_matches('/'), Some(args.model.clone()), options);
    let bar = indicatif::ProgressBar::new(prompts.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {msg} [{elapsed} < {eta}]")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let (mut scores, mut first_ms, mut total_ms, mut cached) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut failures = Vec::new();
    for prompt in &prompts {
        bar.set_message(prompt.id.clone());
        let mut messages = Vec::new();
        if let Some(system) = &args.system {
            messages.push(json!({"role": "system", "content": system}));
        }
        messages.push(json!({"role": "user", "content": prompt.user}));
        let body = json!({
            "model": args.model,
            "messages": messages,
            "tools": prompt.tools,
            "temperature": 0,
            "seed": 0,
            "max_tokens": args.max_tokens,
            "stream": true,
            "stream_options": {"include_usage": true},
        });
        let started = Instant::now();
        match endpoint.send(&body, &mut |_| {}) {
            Ok(answer) => {
                let end = started.elapsed().as_secs_f64() * 1e3;
                total_ms.push(end);
                first_ms.push(answer.first_piece.map_or(end, |t| t.duration_since(started).as_secs_f64() * 1e3));
                if let Some(n) = answer.cached_tokens {
                    cached.push(n as f64);
                }
                let s = score(prompt, &answer);
                if args.per_prompt {
                    bar.suspend(|| eprintln!("{} {s:?} calls {:?} text {:?}", prompt.id, answer.calls, answer.content));
                }
                scores.push((prompt.expect.is_some(), s));
            }
            Err(why) => {
                bar.suspend(|| eprintln!("{}: {why}", prompt.id));
                failures.push(json!({"id": prompt.id, "error": why}));
                scores.push((prompt.expect.is_some(), Score::default()));
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let calls: Vec<Score> = scores.iter().filter(|(c, _)| *c).map(|(_, s)| *s).collect();
    let texts: Vec<Score> = scores.iter().filter(|(c, _)| !*c).map(|(_, s)| *s).collect();
    let count = |list: &[Score], f: fn(&Score) -> bool| list.iter().filter(|s| f(s)).count();
    let report = json!({
        "label": args.label,
        "url": args.url,
        "prompts": args.prompts.display().to_string(),
        "call_prompts": calls.len(),
        "valid_call": count(&calls, |s| s.valid_call),
        "right_arguments": count(&calls, |s| s.right_arguments),
        "right_in_text_only": count(&calls, |s| s.right_in_text),
        "no_fit_prompts": texts.len(),
        "answered_in_text": count(&texts, |s| s.text_answer),
        "failed_requests": failures,
        "first_piece_ms": {"p50": median(&first_ms), "p90": percentile(&first_ms, 0.9)},
        "total_ms": {"p50": median(&total_ms), "p90": percentile(&total_ms, 0.9)},
        "cached_prompt_tokens_p50": (!cached.is_empty()).then(|| median(&cached)),
    });
    if args.json {
        println!("{report}");
    } else {
        let share = |n: usize, of: usize| format!("{n}/{of} ({:.0}%)", 100.0 * n as f64 / of.max(1) as f64);
        println!("{} ({}), {} prompts from {}", args.label, args.url, prompts.len(), args.prompts.display());
        println!("  valid call of the right function  {}", share(count(&calls, |s| s.valid_call), calls.len()));
        println!("  ...with the right arguments       {}", share(count(&calls, |s| s.right_arguments), calls.len()));
        println!("  right call in the text only       {}", share(count(&calls, |s| s.right_in_text), calls.len()));
        println!("  no tool fits: answered in text    {}", share(count(&texts, |s| s.text_answer), texts.len()));
        println!(
            "  first piece p50 {:.0} ms (p90 {:.0}), whole reply p50 {:.0} ms (p90 {:.0}){}",
            median(&first_ms),
            percentile(&first_ms, 0.9),
            median(&total_ms),
            percentile(&total_ms, 0.9),
            if cached.is_empty() {
                String::new()
            } else {
                format!(", cached prompt tokens p50 {:.0}", median(&cached))
            }
        );
        if !failures.is_empty() {
            println!("  {} requests failed", failures.len());
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arguments_match_loosely_on_case_and_number_form() {
        assert!(same(&json!({"city": "Paris", "n": 10}), &json!({"city": " paris", "n": 10.0, "extra": 1})));
        assert!(!same(&json!({"city": "Paris"}), &json!({"town": "Paris"})));
        assert!(!same(&json!({"box": [1, 2]}), &json!({"box": [1, 2, 3]})));
    }

    #[test]
    fn a_call_written_into_the_text_is_found() {
        let text = "Sure:\n```json\n{\"name\": \"pick\", \"arguments\": {\"object\": \"cup\"}}\n```";
        assert_eq!(call_in_text(text), Some(("pick".into(), json!({"object": "cup"}))));
        assert_eq!(call_in_text("no call {here"), None);
    }
}
