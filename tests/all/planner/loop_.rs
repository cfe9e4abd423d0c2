//! The loop with the scripted and replay models, and malformed replies.

use super::*;
use lightplanner::model::replay::ReplayModel;
use lightplanner::model::scripted::ScriptedModel;
use lightplanner::oracle::SimTruth;
use lightplanner::planner::EndReason;
use lightplanner::planner::rerun;
use lightplanner::task;
use serde_json::json;

fn scripted_run(task: &Task, seed: u64, trace: Option<&Path>) -> Summary {
    let robot = task.sim_robot("ur3-tabletop", seed).unwrap();
    let mut model = ScriptedModel::new(task, Box::new(SimTruth(&robot)));
    let writer = trace.map(|p| TraceWriter::create(p).unwrap());
    let mut opts = options(task, MemoryMode::Compact);
    opts.seed = seed;
    Planner::new(&robot, task, opts, writer).run(&mut model, &mut Recorder::default()).unwrap()
}

#[test]
fn scripted_solves_every_shipped_task() {
    for task in task::builtin().unwrap() {
        for seed in [0, 1] {
            let s = scripted_run(&task, seed, None);
            assert!(s.success, "{} seed {seed}: {s:?}", task.name());
            assert_eq!(s.end, EndReason::Finished);
            assert_eq!(s.retries, 0);
            assert_eq!(s.completion_rate, 1.0);
        }
    }
}

#[test]
fn a_recorded_trace_replays_to_the_same_result() {
    let dir = tempfile::tempdir().unwrap();
    for task in task::builtin().unwrap() {
        let recorded = dir.path().join(format!("{}.jsonl", task.name()));
        let first = scripted_run(&task, 1, Some(&recorded));
        // Replay the model's outputs: the same run, byte for byte in everything but timings.
        let robot = task.sim_robot("ur3-tabletop", 1).unwrap();
        let mut model = ReplayModel::open(&recorded).unwrap();
        let again_path = dir.path().join(format!("{}-again.jsonl", task.name()));
        let mut opts = options(&task, MemoryMode::Compact);
        opts.seed = 1;
        let again = Planner::new(&robot, &task, opts, Some(TraceWriter::create(&again_path).unwrap()))
            .run(&mut model, &mut Recorder::default())
            .unwrap();
        assert_eq!((again.success, again.steps, again.actions), (first.success, first.steps, first.actions));
        let strip = |p: &Path| -> Vec<serde_json::Value> {
            std::fs::read_to_string(p)
                .unwrap()
                .lines()
                .map(|l| {
                    let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
                    for key in ["times", "decode_ms", "prefill_ms", "model", "summary", "chain"] {
                        v.as_object_mut().unwrap().remove(key);
                    }
                    v
                })
                .collect()
        };
        assert_eq!(strip(&recorded), strip(&again_path), "{}", task.name());
        // And re-executing the recorded actions gives the same outcomes.
        let report = rerun::rerun(&recorded).unwrap();
        assert!(report.same, "{}: {report:?}", task.name());
        assert_eq!(report.goal_met, Some(true));
    }
}

#[test]
fn rerun_notices_a_changed_outcome() {
    let dir = tempfile::tempdir().unwrap();
    let task = Task::load("stack-red-on-blue").unwrap();
    let path = dir.path().join("t.jsonl");
    scripted_run(&task, 0, Some(&path));
    let text = std::fs::read_to_string(&path).unwrap().replacen("\"status\":\"success\"", "\"status\":\"failed\"", 1);
    std::fs::write(&path, text).unwrap();
    let report = rerun::rerun(&path).unwrap();
    assert!(!report.same);
    assert_eq!(report.mismatches.len(), 1);
}

/// Replies that move nothing, each followed by a valid detection: every bad reply becomes the
/// next prompt's feedback, counts as a retry, and the run recovers.
#[test]
fn malformed_replies_become_feedback_and_the_model_recovers() {
    let task = Task::load("pick-largest-block").unwrap();
    let detect = action("2dDetection", json!({"object": "block"}));
    let cases: Vec<(&str, String, &str)> = vec![
        ("no action", "I think I should pick the block.".into(), "No action found"),
        ("two actions", format!("{detect}\n{detect}"), "Found 2 actions"),
        (
            "broken JSON",
            "[action]{\"name\": \"pick\", \"arguments\": {\"object\": }}[/action]".into(),
            "not valid JSON",
        ),
        ("unknown skill", action("fly", json!({})), "There is no function 'fly'"),
        ("wrong types", action("pick", json!({"object": 3, "box": [1, 2, 3, 4]})), "/object"),
        ("string box", action("pick", json!({"object": "red block", "box": "[1, 2, 3, 4]"})), "/box"),
        ("unknown field", action("2dDetection", json!({"object": "block", "colour": "red"})), "colour"),
        (
            "a box before any detection",
            action("pick", json!({"object": "red block", "box": [300, 200, 340, 240]})),
            "no detection has returned a box yet",
        ),
    ];
    for (what, bad, expected) in cases {
        let mut model = Canned::new(&[&bad, &detect, &action("taskFinish", json!({}))]);
        let (summary, rec, robot) = run_with(&task, &mut model, MemoryMode::Compact, None);
        assert_eq!(summary.retries, 1, "{what}: {summary:?}");
        assert_eq!(summary.end, EndReason::Finished, "{what}");
        let memory = rec.memory_at(2);
        assert!(memory.contains(expected), "{what}: the next prompt lacks '{expected}':\n{memory}");
        let outcome = rec.events.iter().find_map(|e| match e {
            Event::Outcome { step: 1, executed, .. } => Some(*executed),
            _ => None,
        });
        assert_eq!(outcome, Some(false), "{what}: the bad reply was executed");
        let arm = robot.with_backend(|b| b.pose()).unwrap().unwrap();
        assert_eq!((arm.x, arm.y, arm.z), (0.25, 0.0, 0.40), "{what}: the arm left home");
    }
}

#[test]
fn a_string_box_never_moves_the_arm() {
    let task = Task::load("pick-largest-block").unwrap();
    let bad = action("pick", json!({"object": "red block", "box": "[300, 200, 340, 240]"}));
    let mut model = Canned::new(&[&bad]);
    let (summary, rec, robot) = run_with(&task, &mut model, MemoryMode::Compact, None);
    assert_eq!(summary.actions, 0);
    assert!(rec.memory_at(2).contains("/box"));
    let arm = robot.with_backend(|b| b.pose()).unwrap().unwrap();
    assert_eq!((arm.x, arm.y, arm.z), (0.25, 0.0, 0.40), "the arm left home");
}

#[test]
fn the_reference_dialect_string_box_is_repaired_and_recorded() {
    let task = Task::load("pick-largest-block").unwrap();
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    let found = robot.call("2dDetection", &json!({"object": "block"})).unwrap();
    let first = &found.result.unwrap()[0];
    let (label, b) = (first["label"].as_str().unwrap().to_string(), first["box"].clone());
    let boxed = format!("[{}, {}, {}, {}]", b[0], b[1], b[2], b[3]);
    let replies = [
        "<think>Detect first.</think>\n[action]{'name': '2dDetection', 'arguments': {'object': 'block'}}[/action]"
            .to_string(),
        format!(
            "<think>Pick it.</think>\n[action]{{'name': 'pick', 'arguments': {{'object': '{label}', 'box': '{boxed}'}}}}[/action]"
        ),
    ];
    let mut model = Canned::new(&[&replies[0], &replies[1]]);
    let (summary, rec, _robot) = run_with(&task, &mut model, MemoryMode::Compact, None);
    assert_eq!(summary.repairs, 1);
    assert_eq!(summary.retries, 0);
    let executed = rec
        .events
        .iter()
        .any(|e| matches!(e, Event::Outcome { step: 2, executed: true, outcome, .. } if outcome.is_success()));
    assert!(executed, "{:?}", rec.events);
}

#[test]
fn too_many_invalid_replies_end_the_run_cleanly() {
    let task = Task::load("pick-largest-block").unwrap();
    let mut model = Canned::new(&["nothing", "still nothing", "no", "never"]);
    let (summary, _, _) = run_with(&task, &mut model, MemoryMode::Compact, None);
    assert_eq!(summary.end, EndReason::InvalidReplies);
    assert_eq!(summary.retries, 3);
    assert!(!summary.success);
}

#[test]
fn every_trace_line_matches_the_trace_schema() {
    let schema: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(super::repo_root().join("schemas/trace.schema.json")).unwrap())
            .unwrap();
    let validator = jsonschema::draft202012::new(&schema).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.jsonl");
    let task = Task::load("green-block-in-drawer").unwrap();
    scripted_run(&task, 2, Some(&path));
    // Malformed replies too: parse errors and violations have their own shapes.
    let bad = dir.path().join("bad.jsonl");
    let mut model = Canned::new(&["no action here", &action("pick", json!({"object": 1}))]);
    run_with(&task, &mut model, MemoryMode::Full, Some(&bad));
    for file in [&path, &bad] {
        for (i, line) in std::fs::read_to_string(file).unwrap().lines().enumerate() {
            let event: serde_json::Value = serde_json::from_str(line).unwrap();
            let errors: Vec<String> = validator.iter_errors(&event).map(|e| e.to_string()).collect();
            assert!(errors.is_empty(), "{}:{}: {errors:?}\n{line}", file.display(), i + 1);
        }
    }
}

/// A box the model made up (schema-valid, but no detection returned it) is refused before
/// anything moves, and the feedback lists the boxes it may copy.
#[test]
fn a_made_up_box_is_refused_with_the_detected_boxes_listed() {
    let task = Task::load("pick-largest-block").unwrap();
    let detect = action("2dDetection", json!({"object": "block"}));
    let made_up = action("pick", json!({"object": "red block", "box": [1, 2, 30, 40]}));
    let mut model = Canned::new(&[&detect, &made_up]);
    let (summary, rec, robot) = run_with(&task, &mut model, MemoryMode::Compact, None);
    assert_eq!(summary.actions, 1, "only the detection ran: {summary:?}");
    assert_eq!(summary.retries, 1);
    let memory = rec.memory_at(3);
    assert!(memory.contains("[1, 2, 30, 40] is no detected box; for 'red block' copy ["), "{memory}");
    let refused = rec.events.iter().find_map(|e| match e {
        Event::Action { step: 2, valid, violations, .. } => Some((*valid, violations.len())),
        _ => None,
    });
    assert_eq!(refused, Some((false, 1)));
    let arm = robot.with_backend(|b| b.pose()).unwrap().unwrap();
    assert_eq!((arm.x, arm.y, arm.z), (0.25, 0.0, 0.40), "the arm left home");
}

/// Swaps the robot's packs to `next` before step `at`, the way `serve` applies a reload.
struct SwapAt {
    at: usize,
    step: usize,
    next: Option<Vec<std::sync::Arc<lightplanner::pack::LoadedPack>>>,
    events: Vec<Event>,
}

impl Observer for SwapAt {
    fn event(&mut self, event: &Event) {
        self.events.push(event.clone());
    }

    fn before_step(&mut self, robot: &lightplanner::Robot) {
        self.step += 1;
        if self.step == self.at
            && let Some(next) = self.next.take()
        {
            robot.swap_packs(next);
        }
    }
}

#[test]
fn packs_swapped_between_steps_serve_the_next_step_and_the_run_goes_on() {
    use lightplanner::pack::{self, Grant};
    // Version 0.2.0 of the tabletop pack: the same files, another manifest version.
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    std::fs::create_dir_all(dir.path().join("plugins/tabletop")).unwrap();
    std::fs::create_dir_all(dir.path().join("schemas/skills")).unwrap();
    for entry in std::fs::read_dir(root.join("schemas/skills")).unwrap().flatten() {
        std::fs::copy(entry.path(), dir.path().join("schemas/skills").join(entry.file_name())).unwrap();
    }
    let manifest = std::fs::read_to_string(root.join("plugins/tabletop/pack.toml")).unwrap();
    let manifest_path = dir.path().join("plugins/tabletop/pack.toml");
    std::fs::write(&manifest_path, manifest.replace("version = \"0.1.0\"", "version = \"0.2.0\"")).unwrap();
    let granted = lightplanner::capability::Capability::ALL.into_iter().collect();
    let linker = lightplanner::runtime::linker(&granted).unwrap();
    let grant = Grant { granted: &granted, profile: "test", linker: &linker };
    let (next, problems) = pack::inspect(&lightplanner::catalog::Location::Disk(manifest_path), &grant);
    let next = next.unwrap_or_else(|| panic!("{problems:?}"));

    let task = Task::load("stack-red-on-blue").unwrap();
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    let mut model = ScriptedModel::new(&task, Box::new(SimTruth(&robot)));
    let mut observer = SwapAt { at: 3, step: 0, next: Some(vec![std::sync::Arc::new(next)]), events: Vec::new() };
    let summary =
        Planner::new(&robot, &task, options(&task, MemoryMode::Compact), None).run(&mut model, &mut observer).unwrap();
    assert!(summary.success, "{summary:?}");
    assert_eq!(summary.failed_actions, 0);
    let versions: Vec<(usize, String)> = observer
        .events
        .iter()
        .filter_map(|e| match e {
            Event::Action { step, pack: Some(p), .. } => Some((*step, p.version.clone())),
            _ => None,
        })
        .collect();
    assert_eq!(
        versions,
        vec![(1, "0.1.0".into()), (2, "0.1.0".into()), (3, "0.2.0".into()), (4, "0.2.0".into())],
        "the steps before the swap ran on 0.1.0, the ones after on 0.2.0"
    );
}

#[test]
fn the_held_object_is_named_by_the_label_of_the_box_the_pick_took() {
    // A pick that calls its object "block" took the box labelled "yellow block": memory and the
    // put's forced object1 say what the gripper holds, not the word the call used.
    let task = Task::load("pick-largest-block").unwrap();
    let replies = [
        action("2dDetection", json!({"object": "block"})),
        action("pick", json!({"object": "block", "box": [306, 172, 442, 308]})),
        action("taskFinish", json!({})),
    ];
    let mut model = Canned::new(&replies.iter().map(String::as_str).collect::<Vec<_>>());
    let (summary, rec, _robot) = run_with(&task, &mut model, MemoryMode::Compact, None);
    assert!(summary.success, "{summary:?}");
    assert!(rec.memory_at(3).contains("Holding: yellow block."), "{}", rec.memory_at(3));
}

#[test]
fn an_infeasible_pick_is_refused_before_anything_moves_and_counted_apart() {
    let task = Task::load("pick-largest-block").unwrap();
    let red = json!({"object": "red block", "box": [100, 20, 205, 125]});
    let blue = json!({"object": "blue block", "box": [280, 29, 360, 122]});
    let replies = [
        action("2dDetection", json!({"object": "block"})),
        action("pick", red),
        action("pick", blue),
        action("taskFinish", json!({})),
    ];
    let mut model = Canned::new(&replies.iter().map(String::as_str).collect::<Vec<_>>());
    let (summary, rec, robot) = run_with(&task, &mut model, MemoryMode::Compact, None);
    assert_eq!((summary.refusals, summary.retries, summary.failed_actions), (1, 1, 0), "{summary:?}");
    assert_eq!(summary.actions, 3, "detect, pick and finish ran; the second pick did not");
    let refused = rec.events.iter().find_map(|e| match e {
        Event::Outcome { step: 3, outcome, executed, .. } => Some((outcome.clone(), *executed)),
        _ => None,
    });
    let (outcome, executed) = refused.expect("an outcome at step 3");
    assert!(!executed);
    assert_eq!(outcome.cause, Some(lightplanner::Cause::Infeasible));
    assert!(outcome.feedback.as_deref().unwrap().contains("holds red block"), "{outcome:?}");
    assert!(rec.memory_at(4).contains("Holding: red block."), "{}", rec.memory_at(4));
    let state = robot.world_state().unwrap();
    let blue = state.object("blue_block").unwrap();
    assert!(!blue.held && blue.rests_on.is_none(), "the blue block was not touched: {blue:?}");
}

/// A decoder whose grammar engine gives up `failures` times before it answers: what a local
/// model does when llguidance runs out of its lexer limits on a mask.
struct GrammarGivesUp {
    failures: usize,
    canned: Canned,
    grammars: Vec<Option<String>>,
}

impl Model for GrammarGivesUp {
    fn spec(&self) -> String {
        "grammar-gives-up".into()
    }
    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        self.grammars.push(request.grammar.map(str::to_string));
        if self.failures > 0 {
            self.failures -= 1;
            return Err(ModelError::Grammar(
                "constrained decoding: lexer error: too many expressions constructed".into(),
            ));
        }
        self.canned.generate(request, on_token)
    }
    fn constrains(&self) -> bool {
        true
    }
}

#[test]
fn a_step_whose_grammar_gives_up_is_asked_again_under_a_plainer_grammar() {
    let task = Task::load("pick-largest-block").unwrap();
    let detect = action("2dDetection", json!({"object": "block"}));
    let mut model = GrammarGivesUp { failures: 1, canned: Canned::new(&[&detect]), grammars: Vec::new() };
    let (summary, rec, _) = run_with(&task, &mut model, MemoryMode::Compact, None);
    // Step 1 failed once, was asked again and ran; step 2 ends the run (no more replies).
    let ran = rec.events.iter().any(|e| matches!(e, Event::Outcome { step: 1, executed: true, .. }));
    assert!(ran, "the step's second try ran its detection: {summary:?}");
    assert_eq!(summary.end, EndReason::ModelError);
    assert!(summary.detail.as_deref().unwrap().contains("no more canned replies"), "{summary:?}");
    let [first, again, next] = &model.grammars[..] else { panic!("three requests: {:?}", model.grammars.len()) };
    let (first, again, next) = (first.as_deref().unwrap(), again.as_deref().unwrap(), next.as_deref().unwrap());
    // The default grammar forces the host's feedback line; `full` leaves it to the model.
    assert!(first.contains("nothing has been done yet"), "{first}");
    assert!(!again.contains("nothing has been done yet"), "the second try is under a plainer grammar: {again}");
    assert!(next.contains("the detection succeeded"), "the next step is back under the default grammar: {next}");
}

#[test]
fn a_step_whose_grammar_gives_up_twice_ends_the_run_saying_why() {
    let task = Task::load("pick-largest-block").unwrap();
    let mut model = GrammarGivesUp { failures: 2, canned: Canned::new(&[]), grammars: Vec::new() };
    let (summary, _, _) = run_with(&task, &mut model, MemoryMode::Compact, None);
    assert_eq!((summary.end, summary.actions), (EndReason::ModelError, 0), "{summary:?}");
    assert!(summary.detail.as_deref().unwrap().contains("too many expressions constructed"), "{summary:?}");
    assert_eq!(model.grammars.len(), 2, "one try and one under the plainer grammar");
}
