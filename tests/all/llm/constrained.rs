//! Constrained decoding with the real SmolLM2-135M: a model that left to itself writes
//! malformed calls (see `docs/constrained-decoding.md`) yields, under the step grammar, a
//! parseable, schema-valid action whose box came from a detection, at every step of a run.

use super::{model, run_traced};
use lightplanner::action as parse;
use lightplanner::memory::{Candidate, label_matches};
use lightplanner::planner::grammar::{self, Bounds, Constrain, StepInputs, Style};
use serde_json::Value;

/// The shipped robot's tools and their detection-sourced arguments.
fn robot() -> lightplanner::Robot {
    let task = lightplanner::task::Task::load("pick-largest-block").unwrap();
    task.sim_robot("ur3-tabletop", 0).unwrap()
}

const PROMPT: &str = "<|im_start|>system\nYou plan robot actions. Reply with Feedback, Goal and Parameters lines, then [action]{\"name\": ..., \"arguments\": {...}}[/action].<|im_end|>\n<|im_start|>user\nTask goal: Pick up the larger block.\nMemories: Latest detection (step 1, \"block\"), 2 found; copy a box from here:\n- red block: box [100, 200, 140, 240], centre (120, 220), area 1600 px2\n- blue block: box [300, 200, 360, 260], centre (330, 230), area 3600 px2\nThis is step 2 of at most 6.<|im_end|>\n<|im_start|>assistant\n";

#[test]
fn a_constrained_reply_is_a_valid_call_with_a_detected_box() {
    let robot = robot();
    let tools = robot.tools();
    let sources = |skill: &str| robot.detection_sources(skill);
    let candidates = [
        Candidate { label: "red block".into(), bbox: [100.0, 200.0, 140.0, 240.0], step: 1, latest: true },
        Candidate { label: "blue block".into(), bbox: [300.0, 200.0, 360.0, 260.0], step: 1, latest: true },
    ];
    let inputs = StepInputs {
        tools: &tools,
        sources: &sources,
        candidates: &candidates,
        bounds: Bounds::default(),
        facts: None,
        feasible: &|_, _| true,
        held: None,
        feedback: None,
        looked: None,
        task: None,
    };
    let lark = grammar::build(Constrain::Full, Style::Native { reasoning: true }, &inputs).unwrap();
    let mut model = model();
    model.clear_cache();
    model.options.max_tokens = 384;
    model.options.temperature = 0.0;
    let mut streamed = String::new();
    let reply = model.complete(PROMPT, Some(&lark), &mut |t| streamed.push_str(t)).unwrap();
    assert_eq!(reply.text, streamed, "forced tokens are streamed too");
    assert!(reply.text.starts_with("Feedback: "), "{}", reply.text);
    assert!(reply.text.ends_with("[/action]"), "the reply ends with its action: {}", reply.text);
    let action = parse::parse(&reply.text).unwrap_or_else(|e| panic!("{e}: {}", reply.text));
    let stats = reply.constraint.expect("constrained replies report their statistics");
    assert!(stats.forced > 0, "the headers and JSON keys are forced: {stats:?}");
    assert_eq!(stats.sampled, stats.mask_us.len(), "one mask per sampled token");
    assert_eq!(reply.tokens, stats.forced + stats.sampled, "{stats:?}");
    if let Some(bbox) = action.arguments.get("box") {
        let label = action.arguments.get("object").or(action.arguments.get("object2")).unwrap();
        let chosen = candidates.iter().find(|c| c.box_json() == *bbox).expect("the box is a detected one");
        assert!(label_matches(label.as_str().unwrap(), &chosen.label), "{label} does not name the {}", chosen.label);
    }
}

#[test]
fn a_grammar_that_allows_everything_changes_nothing() {
    // Greedy decoding under a grammar that allows everything the model wrote gives the same
    // text: the mask and the forced tokens do not disturb the model where it is already right.
    let mut model = model();
    model.clear_cache();
    model.options.max_tokens = 24;
    model.options.temperature = 0.0;
    let free = model.complete(PROMPT, None, &mut |_| {}).unwrap().text;
    let anything = "start: TEXT\nTEXT: /(.|\\n)*/\n";
    model.clear_cache();
    let constrained = model.complete(PROMPT, Some(anything), &mut |_| {}).unwrap();
    assert_eq!(constrained.text, free);
    assert_eq!(constrained.constraint.unwrap().forced, 0);
}

#[test]
fn a_full_run_under_the_grammar_has_no_invalid_action() {
    let (stdout, events) = run_traced(&["--max-steps", "3", "--constrain", "full"]);
    let actions: Vec<&Value> = events.iter().filter(|e| e["event"] == "action").collect();
    assert!(!actions.is_empty(), "no step was taken: {stdout}");
    for a in &actions {
        assert_eq!(a["valid"], true, "every constrained action parses and is valid: {a}");
    }
    let outputs: Vec<&Value> = events.iter().filter(|e| e["event"] == "model_output").collect();
    assert!(outputs.iter().all(|o| o["constraint"]["forced"].as_u64().unwrap() > 0), "{outputs:?}");
}

#[test]
fn choosing_by_likelihood_takes_the_call_a_plain_prefill_scores_highest() {
    // A short context: the check below prefills it afresh once per token.
    let head = "Pick up the larger block: the blue block (area 3600) or the red block (area 1600).\n[action]{\"name\": \"pick\", \"arguments\": ".to_string();
    let suffixes: Vec<String> = [
        r#"{"object": "red block", "box": [100, 200, 140, 240]}}[/action]"#,
        r#"{"object": "blue block", "box": [300, 200, 360, 260]}}[/action]"#,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut model = model();
    model.clear_cache();
    let (best, scores) = model.choose_continuation(&head, &suffixes).unwrap();
    // The same log-probabilities, token by token, from fresh prefills with no cache reuse.
    let prompt = model.tokenizer.encode(&head).unwrap();
    for (i, suffix) in suffixes.iter().enumerate() {
        let tokens = model.tokenizer.encode(suffix).unwrap();
        let mut plain = 0.0;
        for k in 0..tokens.len() {
            model.clear_cache();
            let context: Vec<u32> = prompt.iter().chain(&tokens[..k]).copied().collect();
            let (logits, _) = model.prefill(&context).unwrap();
            let probs = candle_nn::ops::log_softmax(&logits.flatten_all().unwrap(), candle_core::D::Minus1).unwrap();
            plain += f64::from(probs.to_vec1::<f32>().unwrap()[tokens[k] as usize]);
        }
        assert!(
            (plain - scores[i]).abs() < 0.05 * plain.abs().max(1.0),
            "suffix {i}: batched {} against plain {plain}",
            scores[i]
        );
    }
    let argmax = scores.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).unwrap().0;
    assert_eq!(best, argmax);
}
