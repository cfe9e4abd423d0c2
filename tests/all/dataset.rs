//! The training set of `lightplanner dataset`: deterministic per seed, never a shipped task,
//! every reply accepted by the step grammar of its step, faults injected and recovered from
//! (the samples after one read the failure), and the file in the OpenAI fine-tuning shape.

use crate::planner::grammar::regex_lite_lift;
use crate::support::bin;
use lightplanner::capability::faults::Fault;
use lightplanner::generate::dataset::{
    DatasetOptions, Episode, FaultChoice, Injected, Sample, Stats, episodes, run_episode,
};
use lightplanner::generate::{Shipped, templates};
use lightplanner::llm::constrain::grammar_accepts;

fn make(seed: u64, count: usize, fault_share: f64) -> Vec<Episode> {
    make_from(templates::training(), seed, count, fault_share)
}

fn make_from(templates: Vec<templates::Template>, seed: u64, count: usize, fault_share: f64) -> Vec<Episode> {
    let dir = tempfile::tempdir().unwrap();
    let options =
        DatasetOptions { robot: "ur3-tabletop".into(), episodes: count, seed, fault_share, examples: 0, templates };
    let mut out = Vec::new();
    episodes(&options, dir.path(), |e| {
        out.push(e.clone());
        Ok(())
    })
    .unwrap();
    out
}

fn lines(episodes: &[Episode]) -> Vec<String> {
    episodes
        .iter()
        .filter(|e| e.success)
        .flat_map(|e| e.samples.iter().map(|s| serde_json::to_string(&s.sample).unwrap()))
        .collect()
}

#[test]
fn every_sample_is_a_new_task_whose_reply_follows_its_step_grammar_and_faults_are_recovered_from() {
    let made = make(7, 16, 1.0);
    assert_eq!(made.len(), 16);
    let mut stats = Stats::default();
    made.iter().for_each(|e| stats.add(e));
    assert!(stats.successful >= 13, "episodes recovering from their fault: {stats:?}");
    let shipped = Shipped::load().unwrap();
    for episode in made.iter().filter(|e| e.success) {
        assert_eq!(shipped.clash(&episode.task), None, "{}", episode.task.name());
        for step in &episode.samples {
            let Sample { messages, tools } = &step.sample;
            assert_eq!(messages.first().map(|m| m.role.as_str()), Some("system"));
            assert_eq!(messages.last().map(|m| m.role.as_str()), Some("assistant"));
            assert!(!tools.is_empty());
            let user = &messages[messages.len() - 2].content;
            assert!(user.contains("Memories:"), "{user}");
            assert!(user.contains(&format!("Task goal: {}", episode.task.spec.instruction)), "{user}");
            let reply = &messages.last().unwrap().content;
            let grammar = step.grammar.as_deref().expect("the planner built a grammar for the step");
            assert!(
                grammar_accepts(&regex_lite_lift(grammar), reply).unwrap(),
                "{} step {}: the reply breaks its grammar:\n{reply}",
                episode.task.name(),
                step.step
            );
        }
    }
    // Faults of more than one kind fired, and what follows each reads it from memory.
    assert!(stats.faults.len() >= 3, "fault kinds injected: {:?}", stats.faults);
    assert!(stats.recovery_samples >= 10, "{stats:?}");
    for step in made.iter().flat_map(|e| &e.samples).filter(|s| s.after.is_some()) {
        let reply = &step.sample.messages.last().unwrap().content;
        let feedback = reply.lines().next().unwrap();
        assert!(
            feedback.contains("failed") || feedback.contains("found nothing"),
            "after {:?}: {feedback}",
            step.after
        );
    }
    // A refused call is never a sample: no reply is refused by the grammar (checked above), and
    // an episode with a refusal has a sample fewer than its planning steps.
    assert!(stats.faults.contains_key("rejected-call"), "{:?}", stats.faults);
}

#[test]
fn a_slipped_handle_fails_the_open_and_the_oracle_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let made = lightplanner::generate::generate(40, 3, dir.path()).unwrap();
    let g = made.iter().find(|g| g.task.spec.plan.iter().any(|s| s.skill == "open")).expect("a drawer task");
    let step = g.task.spec.plan.iter().position(|s| s.skill == "open").unwrap();
    let fault = FaultChoice::At { step, fault: Injected::Backend(Fault::HandleSlip) };
    let episode = run_episode(g, "ur3-tabletop", 4, fault, 0).unwrap();
    assert_eq!(episode.fault, Some(Injected::Backend(Fault::HandleSlip)), "{}", g.task.name());
    let replies: Vec<&str> =
        episode.samples.iter().map(|s| s.sample.messages.last().unwrap().content.as_str()).collect();
    assert!(episode.success, "{}: the oracle detects again and opens once more: {replies:#?}", g.task.name());
    let after = episode.samples.iter().find(|s| s.after.is_some()).expect("a sample after the slip");
    let reply = &after.sample.messages.last().unwrap().content;
    assert!(reply.starts_with("Feedback: open failed") && reply.contains("slip"), "{reply}");
}

#[test]
fn the_same_seed_makes_the_same_samples_and_another_seed_other_ones() {
    let a = lines(&make(11, 4, 0.5));
    assert!(!a.is_empty());
    assert_eq!(a, lines(&make(11, 4, 0.5)));
    assert_ne!(a, lines(&make(12, 4, 0.5)));
}

#[test]
fn the_dataset_command_writes_openai_fine_tuning_lines() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("train.jsonl");
    let done = bin().args(["dataset", "--episodes", "3", "--seed", "5", "--json", "--out"]).arg(&out).output().unwrap();
    assert!(done.status.success(), "{}", String::from_utf8_lossy(&done.stderr));
    let stats: serde_json::Value = serde_json::from_slice(&done.stdout).unwrap();
    let text = std::fs::read_to_string(&out).unwrap();
    let n = text.lines().count();
    assert!(n > 3 && stats["samples"] == n, "{stats} against {n} lines");
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(v.as_object().unwrap().keys().collect::<Vec<_>>(), ["messages", "tools"]);
        assert!(v["messages"].as_array().unwrap().iter().all(|m| m["role"].is_string() && m["content"].is_string()));
    }
    assert!(!dir.path().join("train.jsonl.partial").exists());
    let bad = bin().args(["dataset", "--faults", "2", "--out"]).arg(&out).output().unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--faults 2"));
    for (weight, says) in [("two-move=2", "no template named `two-move`"), ("two-moves=x", "a whole number")] {
        let bad = bin().args(["dataset", "--weight", weight, "--out"]).arg(&out).output().unwrap();
        assert_eq!(bad.status.code(), Some(2), "--weight {weight}");
        assert!(String::from_utf8_lossy(&bad.stderr).contains(says), "{}", String::from_utf8_lossy(&bad.stderr));
    }
}

/// Episodes of `template` alone, fault-free.
fn only(template: &str, seed: u64, count: usize) -> Vec<Episode> {
    let all = templates::training();
    let weights: Vec<(String, u32)> = all.iter().map(|t| (t.name.to_string(), u32::from(t.name == template))).collect();
    make_from(templates::weighted(&weights).unwrap(), seed, count, 0.0)
}

#[test]
fn two_move_episodes_finish_only_after_both_moves_and_compare_the_sized_block() {
    let made = only("two-moves", 3, 8);
    assert_eq!(made.len(), 8);
    // An episode ends unwritten where the oracle would need a query the step grammar does not
    // offer: a noisy detection missed the target, and a model can ask again by no name it
    // knows (gen-3-00030: the smallest block, by its label, before any look showed it).
    let made: Vec<&Episode> = made.iter().filter(|e| e.success).collect();
    assert!(made.len() >= 7, "{} of 8 episodes proven", made.len());
    let shipped = Shipped::load().unwrap();
    let mut compared = 0;
    for episode in made {
        let name = episode.task.name();
        assert_eq!(shipped.clash(&episode.task), None, "{name}");
        let replies: Vec<&str> =
            episode.samples.iter().map(|s| s.sample.messages.last().unwrap().content.as_str()).collect();
        let action = |r: &str| r.lines().last().unwrap_or("").to_string();
        let picks = replies.iter().filter(|r| action(r).contains("\"pick\"")).count();
        let puts = replies.iter().filter(|r| action(r).contains("\"put\"")).count();
        assert_eq!((picks, puts), (2, 2), "{name}: {replies:#?}");
        assert!(action(replies.last().unwrap()).contains("taskFinish"), "{name}");
        assert!(replies[..replies.len() - 1].iter().all(|r| !action(r).contains("taskFinish")), "{name}");
        let instruction = episode.task.spec.instruction.to_lowercase();
        for word in ["largest", "smallest"].iter().filter(|w| instruction.contains(*w)) {
            let line = format!("the {word} (area");
            assert!(replies.iter().any(|r| r.contains(&line)), "{name}: no comparison for the {word}: {replies:#?}");
            compared += 1;
        }
    }
    assert!(compared >= 2, "size words in only {compared} of the two-move tasks");
}

#[test]
fn template_weights_repeat_a_template_and_an_unknown_name_is_refused() {
    let rotation = templates::weighted(&[("two-moves".into(), 3), ("press".into(), 0)]).unwrap();
    let count = |name: &str| rotation.iter().filter(|t| t.name == name).count();
    assert_eq!((count("two-moves"), count("press"), count("by-size")), (3, 0, 1));
    assert_eq!(rotation.len(), templates::training().len() - 1 + 2);
    let refused = templates::weighted(&[("two-move".into(), 2)]).err().unwrap();
    assert!(refused.contains("`two-move`") && refused.contains("two-moves"), "{refused}");
    let none: Vec<(String, u32)> = templates::training().iter().map(|t| (t.name.to_string(), 0)).collect();
    assert!(templates::weighted(&none).is_err());
    // The dataset's rotation turns per task made, so the weights are the shares of the tasks
    // (two full turns of the rotation: each template's weight twice), however often a
    // template's scene does not suit it.
    let dir = tempfile::tempdir().unwrap();
    let made = lightplanner::generate::generate_from(
        &rotation,
        lightplanner::generate::Turn::EachTask,
        2 * rotation.len(),
        11,
        dir.path(),
    )
    .unwrap();
    let made_by = |name: &str| made.iter().filter(|g| g.template == name).count();
    assert_eq!((made_by("two-moves"), made_by("press"), made_by("by-size"), made_by("on-top")), (6, 0, 2, 2));
}
