//! The step grammar, without a model: generated for every pack in `plugins/`, compiled by
//! llguidance, and checked byte by byte against replies it must accept and refuse; and the
//! scripted oracle's replies, on every shipped task, accepted by the grammar of their step.

use super::*;
use lightplanner::catalog::Location;
use lightplanner::llm::constrain::grammar_accepts;
use lightplanner::memory::Candidate;
use lightplanner::model::scripted::ScriptedModel;
use lightplanner::oracle::SimTruth;
use lightplanner::pack::manifest::PackManifest;
use lightplanner::planner::grammar::{self, Bounds, Constrain, Queries, StepInputs, Style};
use lightplanner::schema::{DetectionSource, SkillSchema};
use lightplanner::task;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Each skill's detection-sourced arguments.
type Sources = BTreeMap<String, Vec<DetectionSource>>;

/// Every pack under `plugins/`: its tools (as the model sees them) and detection sources.
fn packs() -> Vec<(String, Vec<Value>, Sources)> {
    let mut out = Vec::new();
    let mut dirs: Vec<PathBuf> =
        std::fs::read_dir(repo_root().join("plugins")).unwrap().map(|e| e.unwrap().path()).collect();
    dirs.sort();
    for dir in dirs {
        let location = Location::Disk(dir.join("pack.toml"));
        let Ok(manifest) = PackManifest::load(&location) else { continue };
        let (mut tools, mut sources) = (Vec::new(), BTreeMap::new());
        for (skill, file) in &manifest.skills {
            let schema = SkillSchema::load(&location.sibling(&file.schema), skill).unwrap();
            tools.push(schema.as_tool());
            sources.insert(skill.clone(), schema.detection_sources().to_vec());
        }
        out.push((manifest.name, tools, sources));
    }
    assert!(!out.is_empty(), "no pack found under plugins/");
    out
}

/// The byte-per-token checker counts bytes as tokens: lift the token bounds for it.
fn unbounded() -> Bounds {
    Bounds { line: 100_000, parameters: 100_000, free: 100_000 }
}

fn lark(tools: &[Value], sources: &Sources, seen: &[Candidate], c: Constrain) -> String {
    let lookup = |skill: &str| sources.get(skill).cloned().unwrap_or_default();
    let inputs = StepInputs {
        tools,
        sources: &lookup,
        candidates: seen,
        bounds: unbounded(),
        facts: None,
        feasible: &|_, _| true,
        held: None,
        feedback: None,
        looked: None,
        task: None,
    };
    grammar::build(c, Style::Native { reasoning: true }, &inputs).expect("a grammar unless off")
}

fn reply(call: &str) -> String {
    format!(
        "Feedback: the detection found two blocks.\nGoal: pick the red one.\nParameters: its box.\n[action]{call}[/action]"
    )
}

fn seen() -> Vec<Candidate> {
    vec![
        Candidate { label: "red block".into(), bbox: [10.0, 20.0, 30.0, 40.0], step: 1, latest: true },
        Candidate { label: "bowl".into(), bbox: [100.0, 120.0, 180.0, 200.0], step: 1, latest: true },
    ]
}

#[test]
fn every_pack_in_plugins_yields_a_compiling_grammar_in_every_mode() {
    for (pack, tools, sources) in packs() {
        for constrain in [Constrain::Action, Constrain::Full, Constrain::Grounded, Constrain::Bound] {
            for candidates in [vec![], seen(), blocks()] {
                let text = lark(&tools, &sources, &candidates, constrain);
                grammar_accepts(&text, "").unwrap_or_else(|e| panic!("pack {pack}, {constrain:?}: {e}\n{text}"));
            }
            let lookup = |skill: &str| sources.get(skill).cloned().unwrap_or_default();
            let inputs = StepInputs {
                tools: &tools,
                sources: &lookup,
                candidates: &[],
                bounds: Bounds::default(),
                facts: None,
                feasible: &|_, _| true,
                held: None,
                feedback: None,
                looked: None,
                task: None,
            };
            for style in [Style::Native { reasoning: false }, Style::Reference] {
                let text = grammar::build(constrain, style, &inputs).unwrap();
                grammar_accepts(&text, "").unwrap_or_else(|e| panic!("pack {pack}, {style:?}: {e}\n{text}"));
            }
        }
        let lookup = |skill: &str| sources.get(skill).cloned().unwrap_or_default();
        let inputs = StepInputs {
            tools: &tools,
            sources: &lookup,
            candidates: &[],
            bounds: Bounds::default(),
            facts: None,
            feasible: &|_, _| true,
            held: None,
            feedback: None,
            looked: None,
            task: None,
        };
        assert!(grammar::build(Constrain::Off, Style::Native { reasoning: true }, &inputs).is_none());
    }
}

#[test]
fn the_tabletop_grammar_accepts_valid_steps_and_refuses_everything_else() {
    let (_, tools, sources) = packs().into_iter().find(|(name, ..)| name == "tabletop").expect("the tabletop pack");
    let full = lark(&tools, &sources, &seen(), Constrain::Full);
    let accepts = |text: &str| grammar_accepts(&full, text).unwrap();
    let pick = r#"{"name": "pick", "arguments": {"object": "red block", "box": [10, 20, 30, 40]}}"#;
    assert!(accepts(&reply(pick)), "{full}");
    let put =
        r#"{"name": "put", "arguments": {"object1": "red block", "object2": "bowl", "box": [100, 120, 180, 200]}}"#;
    assert!(accepts(&reply(put)));
    assert!(accepts(&reply(r#"{"name": "2dDetection", "arguments": {"object": "green block"}}"#)));
    assert!(accepts(&reply(r#"{"name": "taskFinish", "arguments": {}}"#)));
    let refused = [
        ("a made-up box", r#"{"name": "pick", "arguments": {"object": "red block", "box": [11, 20, 30, 40]}}"#),
        (
            "a box of another label",
            r#"{"name": "pick", "arguments": {"object": "red block", "box": [100, 120, 180, 200]}}"#,
        ),
        ("an unknown skill", r#"{"name": "fly", "arguments": {}}"#),
        ("a missing argument", r#"{"name": "2dDetection", "arguments": {}}"#),
        ("an unknown argument", r#"{"name": "2dDetection", "arguments": {"object": "block", "colour": "red"}}"#),
        ("a string box", r#"{"name": "pick", "arguments": {"object": "red block", "box": "[10, 20, 30, 40]"}}"#),
        ("python quoting", r#"{'name': 'taskFinish', 'arguments': {}}"#),
        ("an empty object name", r#"{"name": "2dDetection", "arguments": {"object": ""}}"#),
    ];
    for (what, call) in refused {
        assert!(!accepts(&reply(call)), "{what} was accepted");
    }
    assert!(!accepts(&format!("{}\nmore text", reply(pick))), "text after the action");
    assert!(!accepts(pick), "an action without the reasoning headers");
    assert!(!accepts(&reply(pick).replace("\nGoal: pick the red one.", "")), "a missing level");

    // With nothing detected, only the skills that take no box can be called.
    let blind = lark(&tools, &sources, &[], Constrain::Full);
    assert!(!grammar_accepts(&blind, &reply(pick)).unwrap());
    assert!(grammar_accepts(&blind, &reply(r#"{"name": "2dDetection", "arguments": {"object": "block"}}"#)).unwrap());

    // `action` leaves the reasoning free but not the call.
    let action_only = lark(&tools, &sources, &seen(), Constrain::Action);
    let free = format!("I will pick it now, [10, 20] looks right.\n\n[action]{pick}[/action]");
    assert!(grammar_accepts(&action_only, &free).unwrap());
    let bad = r#"{"name": "pick", "arguments": {"object": "red block", "box": [1, 2, 3, 4]}}"#;
    assert!(!grammar_accepts(&action_only, &format!("Thinking.\n[action]{bad}[/action]")).unwrap());
}

/// Three blocks and a bowl: the yellow block is the largest and the rightmost, the green one
/// the smallest, the red one the leftmost.
fn blocks() -> Vec<Candidate> {
    let at = |label: &str, bbox: [f64; 4]| Candidate { label: label.into(), bbox, step: 1, latest: true };
    vec![
        at("red block", [10.0, 20.0, 40.0, 50.0]),
        at("yellow block", [300.0, 20.0, 400.0, 120.0]),
        at("green block", [150.0, 20.0, 170.0, 40.0]),
        at("bowl", [500.0, 300.0, 580.0, 380.0]),
    ]
}

#[test]
fn the_grounded_grammar_follows_a_goal_that_names_its_object_with_the_writers_line_and_its_box() {
    let (_, tools, sources) = packs().into_iter().find(|(name, ..)| name == "tabletop").expect("the tabletop pack");
    let grounded = lark(&tools, &sources, &blocks(), Constrain::Grounded);
    let accepts = |text: &str| grammar_accepts(&grounded, text).unwrap_or_else(|e| panic!("{e}\n{grounded}"));
    let step = |goal: &str, parameters: &str, call: &str| {
        format!("Feedback: the detection succeeded.\nGoal: {goal}\nParameters: {parameters}\n[action]{call}[/action]")
    };
    let goal = "Pick up the largest block; next I pick the largest block.";
    let comparison = "by area the yellow block is the largest (area 10000): box [300, 20, 400, 120].";
    let yellow = r#"{"name": "pick", "arguments": {"object": "yellow block", "box": [300, 20, 400, 120]}}"#;
    let red = r#"{"name": "pick", "arguments": {"object": "red block", "box": [10, 20, 40, 50]}}"#;
    assert!(accepts(&step(goal, comparison, yellow)), "{grounded}");
    assert!(!accepts(&step(goal, comparison, red)), "another block's box after the comparison");
    assert!(!accepts(&step(goal, "the red block's box is [10, 20, 40, 50].", red)), "a parameter line of its own");
    assert!(
        !accepts(&step(goal, "by area the red block is the largest (area 900): box [10, 20, 40, 50].", red)),
        "a false comparison"
    );
    let smallest = "by area the green block is the smallest (area 400): box [150, 20, 170, 40].";
    let green = r#"{"name": "pick", "arguments": {"object": "green block", "box": [150, 20, 170, 40]}}"#;
    assert!(accepts(&step("Pick the smallest block; next I pick the smallest block.", smallest, green)));
    let second = "from left to right (red block, green block, yellow block) the green block is the second from \
                  the left (centre x 160): box [150, 20, 170, 40].";
    assert!(accepts(&step("Pick it; next I pick the second block from the left.", second, green)));
    // Nearest to an object of another kind: the distances from its centre.
    let near = "Pick the block nearest to the bowl; next I pick the block nearest to the bowl.";
    let distances = "distance from the bowl's centre (540, 340): yellow block 330 < green block 490 < red block 598, \
                     so the nearest is the yellow block: box [300, 20, 400, 120].";
    assert!(accepts(&step(near, distances, yellow)));
    assert!(!accepts(&step(near, distances, red)), "another block's box after the distances");
    assert!(!accepts(&step(near, "red block 10 < yellow block 330, so the red block.", red)), "invented distances");
    // By the instruction's own comparison word.
    assert!(accepts(&step("Pick the larger block; next I pick the larger block.", comparison, yellow)));
    assert!(!accepts(&step("Pick the larger block; next I pick the larger block.", comparison, red)));
    // "pick up the X" names it as "pick the X" does.
    assert!(accepts(&step("Pick the larger block; next I pick up the larger block.", comparison, yellow)));
    assert!(!accepts(&step("Pick the larger block; next I pick up the larger block.", comparison, red)));
    assert!(!accepts(&step("Pick the larger block; next I pick up the larger block.", "its box.", yellow)));
    // The one block lying within another kind's box: in the bowl, or in an open drawer.
    let mut in_bowl = blocks();
    in_bowl.push(Candidate { label: "blue block".into(), bbox: [510.0, 310.0, 550.0, 350.0], step: 2, latest: true });
    let inside = lark(&tools, &sources, &in_bowl, Constrain::Grounded);
    let blue = r#"{"name": "pick", "arguments": {"object": "blue block", "box": [510, 310, 550, 350]}}"#;
    let within = "the blue block's box lies within the bowl's: box [510, 310, 550, 350].";
    for goal in [
        "Pick it; next I pick the block in the bowl.",
        "Pick it; next I pick the block hidden in the bowl.",
        "Pick it; next I pick up the block from the bowl handle.",
    ] {
        assert!(grammar_accepts(&inside, &step(goal, within, blue)).unwrap(), "{goal}");
        assert!(!grammar_accepts(&inside, &step(goal, within, red)).unwrap(), "{goal}: another block");
    }
    // A goal that names its object by its label gets that label's box.
    let named = "Pick the red block; next I pick the red block.";
    assert!(accepts(&step(named, "the red block's box is [10, 20, 40, 50].", red)));
    assert!(!accepts(&step(named, "the red block's box is [300, 20, 400, 120].", yellow)), "another label's box");
    assert!(!accepts(&step(named, "its box.", red)), "a parameter line of its own");
    // A goal that names no object the candidates single out is free, and so is what follows.
    assert!(accepts(&step("Pick a block; next I pick the block.", "the first box.", yellow)));
    // `put` names the place by the property: the bowl is alone of its kind, so a block is.
    let put = r#"{"name": "put", "arguments": {"object1": "red block", "object2": "yellow block", "box": [300, 20, 400, 120]}}"#;
    let stack = "Stack it; next I put the red block on or into the largest block.";
    assert!(accepts(&step(stack, comparison, put)));
    assert!(!accepts(&step(stack, "its box.", put)));
    // With one block there is nothing to compare: the goal line is free.
    let one = lark(&tools, &sources, &seen(), Constrain::Grounded);
    let red_pick = r#"{"name": "pick", "arguments": {"object": "red block", "box": [10, 20, 30, 40]}}"#;
    assert!(grammar_accepts(&one, &step(goal, "its box.", red_pick)).unwrap());
}

/// The oracle as a constraining model: it checks each of its replies against the grammar the
/// planner built for that step.
struct Checked<'a> {
    inner: ScriptedModel<'a>,
    steps: usize,
}

impl Model for Checked<'_> {
    fn spec(&self) -> String {
        "scripted+grammar".into()
    }

    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        let reply = self.inner.generate(request, on_token)?;
        let lark = request.grammar.expect("a constraining model gets a grammar");
        let lifted = regex_lite_lift(lark);
        assert!(
            grammar_accepts(&lifted, &reply.text).unwrap(),
            "step {}: the oracle's reply breaks its grammar:\n{}\n--- grammar:\n{lark}",
            request.step,
            reply.text
        );
        self.steps += 1;
        Ok(reply)
    }

    fn constrains(&self) -> bool {
        true
    }
}

/// `max_tokens=N` raised out of reach (bytes are tokens for the checker).
pub(crate) fn regex_lite_lift(lark: &str) -> String {
    let mut out = String::new();
    let mut rest = lark;
    while let Some(at) = rest.find("max_tokens=") {
        out.push_str(&rest[..at]);
        out.push_str("max_tokens=100000");
        rest = rest[at + "max_tokens=".len()..].trim_start_matches(|c: char| c.is_ascii_digit());
    }
    out.push_str(rest);
    out
}

/// The oracle on `task` (seed 1, compact memory, `adjust`ed), every reply checked against its
/// step's grammar; it must succeed. The summary, the steps checked and the events.
fn checked_run(task: &task::Task, adjust: impl FnOnce(&mut RunOptions)) -> (Summary, usize, Recorder) {
    checked_run_at(task, 1, adjust)
}

/// [`checked_run`] at `seed`.
fn checked_run_at(task: &task::Task, seed: u64, adjust: impl FnOnce(&mut RunOptions)) -> (Summary, usize, Recorder) {
    let robot = task.sim_robot("ur3-tabletop", seed).unwrap();
    let mut model = Checked { inner: ScriptedModel::new(task, Box::new(SimTruth(&robot))), steps: 0 };
    let mut opts = options(task, MemoryMode::Compact);
    opts.seed = seed;
    adjust(&mut opts);
    let what = format!("{:?}, plan {}, seed {seed}", opts.constrain, opts.plan);
    let mut recorder = Recorder::default();
    let summary = Planner::new(&robot, task, opts, None).run(&mut model, &mut recorder).unwrap();
    assert!(summary.success, "{what}, {}: {summary:?}", task.name());
    (summary, model.steps, recorder)
}

#[test]
fn the_oracles_replies_follow_their_step_grammar_on_every_shipped_task() {
    for constrain in [Constrain::Full, Constrain::Grounded, Constrain::Bound] {
        let (mut steps, mut compared) = (0, 0);
        for task in task::builtin().unwrap() {
            let (_, checked, recorder) = checked_run(&task, |opts| opts.constrain = constrain);
            steps += checked;
            compared += recorder
                .events
                .iter()
                .filter(|e| matches!(e, Event::ModelOutput { text, .. } if text.contains("Parameters: by area") || text.contains("Parameters: from left to right")))
                .count();
        }
        assert!(steps > 20, "{constrain:?}: only {steps} steps checked");
        // The grounded alternatives are the ones these replies take.
        assert!(compared >= 5, "{constrain:?}: only {compared} replies compared boxes");
    }
}

/// The benchmark's tasks, each suite's, loaded from `tasks/<suite>/`.
fn suite_tasks(suite: &str) -> Vec<task::Task> {
    let mut tasks = Vec::new();
    for entry in std::fs::read_dir(repo_root().join("tasks").join(suite)).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|x| x == "json") && path.file_name().is_some_and(|n| n != "suite.json") {
            tasks.push(task::Task::load(path.to_str().unwrap()).unwrap());
        }
    }
    assert!(tasks.len() >= 3, "{suite}: {} tasks", tasks.len());
    tasks
}

/// Under the default grammar a model can take every step the oracle takes, in every benchmark
/// task at every seed the benchmark runs: a refused step is one no constrained model can take
/// (`box-plate-then-hold-blue` offered no pick before its last part, `hidden-block-on-red-
/// close-drawer` at seed 3 no second look for the block the first one missed).
#[test]
fn the_oracles_replies_follow_the_default_grammar_on_every_benchmark_task_at_seeds_0_to_3() {
    let mut steps = 0;
    for suite in ["lightplan-sim", "lightplan-sim-unseen", "outside-bank"] {
        for task in suite_tasks(suite) {
            for seed in 0..4 {
                steps += checked_run_at(&task, seed, |_| {}).1;
            }
        }
    }
    assert!(steps > 43 * 4 * 5, "only {steps} steps checked");
}

/// The oracle as a constraining model that also tries, at every step, every call the robot's
/// feasibility check refuses there, and proves the step grammar refuses it too.
struct Prober<'a> {
    inner: ScriptedModel<'a>,
    robot: &'a lightplanner::Robot,
    instruction: String,
    refused: usize,
    offered: usize,
}

impl Model for Prober<'_> {
    fn spec(&self) -> String {
        "scripted+probe".into()
    }

    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        let lark = regex_lite_lift(request.grammar.expect("a constraining model gets a grammar"));
        let feasibility = self.robot.feasibility();
        let mut seen: Vec<&str> = Vec::new();
        for (bbox, label) in feasibility.tracked.detections.iter().rev() {
            if seen.contains(&label.as_str()) {
                continue;
            }
            seen.push(label);
            let boxed: Vec<Value> = bbox.iter().map(|v| Value::from(*v as i64)).collect();
            for tool in request.tools {
                let function = &tool["function"];
                let name = function["name"].as_str().unwrap();
                if self.robot.detection_sources(name).is_empty() {
                    continue;
                }
                let mut args = serde_json::json!({"object": label, "box": boxed});
                if name == "put" {
                    let held = feasibility.tracked.held_label.as_deref().unwrap_or("red block");
                    args = serde_json::json!({"object1": held, "object2": label, "box": boxed});
                }
                let call = lightplanner::action::write_call(name, &args, function.get("parameters"));
                // The host's feedback line and what is left of the task: the default (bound)
                // grammar forces them; "<verb> it." announces the skill without naming a box.
                let feedback = lightplanner::reasoning::feedback(request.history);
                let goal = lightplanner::progress::remaining(&self.instruction, request.history);
                let words = format!("{} it.", lightplanner::reasoning::verb(name));
                let text = bound_step(&feedback, &goal, &words, &call);
                let accepted = grammar_accepts(&lark, &text).unwrap();
                match feasibility.allows(name, Some(label)) {
                    Err(why) => {
                        assert!(
                            !accepted,
                            "step {}: the grammar offers an infeasible call ({why}):\n{text}",
                            request.step
                        );
                        self.refused += 1;
                    }
                    // The same call made feasible is offered (the probe is not refused for its
                    // spelling), whenever the box is one the grammar still offers.
                    Ok(()) if accepted => self.offered += 1,
                    Ok(()) => {}
                }
            }
        }
        self.inner.generate(request, on_token)
    }

    fn constrains(&self) -> bool {
        true
    }
}

#[test]
fn the_step_grammar_offers_no_infeasible_call_in_any_state_the_oracle_passes_through() {
    let (mut refused, mut offered) = (0, 0);
    for task in task::builtin().unwrap().into_iter().filter(|t| t.robot() == "ur3-tabletop") {
        let robot = task.sim_robot("ur3-tabletop", 1).unwrap();
        let inner = ScriptedModel::new(&task, Box::new(SimTruth(&robot)));
        let instruction = task.spec.instruction.clone();
        let mut model = Prober { inner, robot: &robot, instruction, refused: 0, offered: 0 };
        let mut opts = options(&task, MemoryMode::Compact);
        opts.seed = 1;
        let summary = Planner::new(&robot, &task, opts, None).run(&mut model, &mut Recorder::default()).unwrap();
        assert!(summary.success, "{}: {summary:?}", task.name());
        assert_eq!(summary.refusals, 0, "{}: the oracle made an infeasible call", task.name());
        refused += model.refused;
        offered += model.offered;
    }
    // Picks while holding, pushButton on blocks, put with an empty hand: many per task.
    assert!(refused > 50, "only {refused} infeasible calls were tried");
    assert!(offered > 20, "only {offered} feasible probes were offered: the probe's calls are misspelt");
}

#[test]
fn the_oracles_plans_follow_the_plan_grammar_and_are_ticked_off_on_every_shipped_task() {
    let mut plans = 0;
    for task in task::builtin().unwrap().into_iter().filter(|t| t.robot() == "ur3-tabletop") {
        let (summary, _, recorder) = checked_run(&task, |opts| opts.plan = true);
        let written =
            recorder.events.iter().filter(|e| matches!(e, Event::Plan { subgoals, .. } if *subgoals > 0)).count();
        assert_eq!(written, 1, "{}: one plan, before step 1", task.name());
        // Before the finishing call every subgoal but the finish is ticked.
        let last = recorder.memory_at(summary.steps);
        let open: Vec<&str> = last.lines().filter(|l| l.contains(". [ ] ")).collect();
        assert_eq!(open.len(), 1, "{}: {last}", task.name());
        assert!(open[0].contains("taskFinish  <- next"), "{}: {last}", task.name());
        plans += 1;
    }
    assert!(plans >= 10, "only {plans} tasks planned");
}

/// Replies in order, as a constraining model, keeping each step's grammar and the writer's
/// feedback line on the history it was asked with.
struct Grammars {
    replies: Vec<&'static str>,
    seen: Vec<String>,
    feedback: Vec<String>,
}

impl Model for Grammars {
    fn spec(&self) -> String {
        "grammars".into()
    }
    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        self.seen.push(request.grammar.unwrap_or_default().to_string());
        self.feedback.push(lightplanner::reasoning::feedback(request.history));
        let text = self.replies.remove(0).to_string();
        on_token(&text);
        Ok(Reply { text, ..Default::default() })
    }
    fn constrains(&self) -> bool {
        true
    }
}

#[test]
fn a_third_identical_detection_in_a_row_is_not_offered() {
    let mut task = task::Task::load("pick-largest-block").unwrap();
    // An instruction of no skill's verb, so finishing stays offered throughout.
    task.spec.instruction = "Look around the table.".into();
    // Found, or found nothing twice (the scene has no cup): a third asks for nothing new.
    for query in ["block", "cup"] {
        let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
        let detect: &'static str = Box::leak(
            format!(
                "Feedback: a.\nGoal: b.\nParameters: c.\n[action]{{\"name\": \"2dDetection\", \"arguments\": {{\"object\": \"{query}\"}}}}[/action]"
            )
            .into_boxed_str(),
        );
        let finish =
            "Feedback: a.\nGoal: b.\nParameters: c.\n[action]{\"name\": \"taskFinish\", \"arguments\": {}}[/action]";
        let mut model = Grammars { replies: vec![detect, detect, finish], seen: vec![], feedback: vec![] };
        // Under `full` the model writes its own feedback line ("a."); `bound` forces the host's.
        let opts = RunOptions { constrain: Constrain::Full, ..options(&task, MemoryMode::Compact) };
        Planner::new(&robot, &task, opts, None).run(&mut model, &mut Recorder::default()).unwrap();
        let offers = |lark: &str| grammar_accepts(&regex_lite_lift(lark), detect).unwrap();
        assert!(offers(&model.seen[0]));
        // A detection that found something is not asked again at once; one that found nothing
        // may be (a noisy detection misses an object now and then).
        assert_eq!(offers(&model.seen[1]), query == "cup", "{query}: a second time in a row");
        assert!(!offers(&model.seen[2]), "{query}: the third identical detection in a row is left out");
        assert!(grammar_accepts(&regex_lite_lift(&model.seen[2]), finish).unwrap());
    }
}

/// The reply of a step under `full`: the feedback line given, a goal without "; next I ", and
/// the call.
fn plain_step(feedback: &str, call: &str) -> String {
    format!("Feedback: {feedback}\nGoal: b.\nParameters: c.\n[action]{call}[/action]")
}

/// The reply of a step under the default (`bound`) grammar: the host's feedback line and what
/// is left of the task, the words after "; next I " and the call.
fn bound_step(feedback: &str, task: &str, words: &str, call: &str) -> String {
    // After a quoted query the grammar forces the writer's parameter line.
    let parameters = match words.strip_prefix("detect \"").and_then(|rest| rest.split_once('"')) {
        Some((query, _)) => format!("the query is \"{query}\"."),
        None => "c.".to_string(),
    };
    format!("Feedback: {feedback}\nGoal: {task}; next I {words}\nParameters: {parameters}\n[action]{call}[/action]")
}

#[test]
fn since_the_last_move_a_query_that_found_something_and_the_labels_found_are_not_asked_again() {
    let task = task::Task::load("pick-largest-block").unwrap();
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    let call = |query: &str| format!(r#"{{"name": "2dDetection", "arguments": {{"object": "{query}"}}}}"#);
    let finish = r#"{"name": "taskFinish", "arguments": {}}"#;
    let replies: Vec<&'static str> = ["block", "bowl"]
        .iter()
        .map(|q| call(q))
        .chain([finish.to_string()])
        .map(|r| &*Box::leak(plain_step("a.", &r).into_boxed_str()))
        .collect();
    let mut model = Grammars { replies, seen: vec![], feedback: vec![] };
    let opts = RunOptions { constrain: Constrain::Full, ..options(&task, MemoryMode::Compact) };
    let mut recorder = Recorder::default();
    Planner::new(&robot, &task, opts, None).run(&mut model, &mut recorder).unwrap();
    let found: Vec<String> = recorder
        .events
        .iter()
        .filter_map(|e| match e {
            Event::Outcome { outcome, .. } => outcome.result.clone(),
            _ => None,
        })
        .take(1)
        .flat_map(|r| r.as_array().cloned().unwrap_or_default())
        .filter_map(|d| d["label"].as_str().map(str::to_string))
        .collect();
    assert!(found.iter().any(|l| l.ends_with("block")), "the blocks were found: {found:?}");
    let offers =
        |lark: &str, query: &str| grammar_accepts(&regex_lite_lift(lark), &plain_step("a.", &call(query))).unwrap();
    // After "block" found the blocks: not "block" again, in any case or more words, nor a block found.
    for lark in &model.seen[1..3] {
        for query in ["block", "Block", "BLOCK", "blocks", "block to get the boxes I need"] {
            assert!(!offers(lark, query), "{query}: asked since the last move");
        }
        for label in &found {
            assert!(!offers(lark, label) && !offers(lark, &label.to_uppercase()), "{label}: found since the last move");
            // Nor its first words, which look for less of it; other words after them may.
            let (first, _) = label.split_once(' ').expect("a colour and a kind");
            assert!(!offers(lark, first) && !offers(lark, &first.to_uppercase()), "{first}: the start of {label}");
            assert!(offers(lark, &format!("{first} cube")), "{first} cube: another query");
        }
        for query in ["bloc", "cup", "drawer handle", "kid's cup", "x-ray 2"] {
            assert!(offers(lark, query), "{query}: another query");
        }
        // A query is a name: no lists, no JSON.
        for query in ["cup, plate", "cup}}", "cup."] {
            assert!(!offers(lark, query), "{query}: not a name");
        }
    }
    assert!(offers(&model.seen[1], "bowl"), "not asked yet");
    assert!(!offers(&model.seen[2], "bowl") && !offers(&model.seen[2], "bowl to get the boxes I need"));
}

/// `task` run at seed 0 under `--constrain full` on these calls, one per step with a plain
/// reasoning line: the model that saw each step's grammar and feedback.
fn scripted_full(task: &task::Task, calls: &[String]) -> Grammars {
    let replies = calls.iter().map(|r| &*Box::leak(plain_step("a.", r).into_boxed_str())).collect();
    let mut model = Grammars { replies, seen: vec![], feedback: vec![] };
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    let opts = RunOptions { constrain: Constrain::Full, ..options(task, MemoryMode::Compact) };
    Planner::new(&robot, task, opts, None).run(&mut model, &mut Recorder::default()).unwrap();
    model
}

#[test]
fn a_pick_moves_only_what_it_took_so_what_was_found_before_it_stays_refused_until_a_put() {
    let mut task = task::Task::load("pick-largest-block").unwrap();
    // Two parts: after the first put, looking on is offered.
    task.spec.instruction = "Put the largest block in the bowl, then put the smallest block in the bowl.".into();
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    let found = |query: &str| {
        let seen = robot.call("2dDetection", &serde_json::json!({ "object": query })).unwrap().result.unwrap();
        seen.as_array()
            .unwrap()
            .iter()
            .map(|d| (d["label"].as_str().unwrap().to_string(), d["box"].clone()))
            .collect::<Vec<_>>()
    };
    let blocks = found("block");
    let (label, bbox) = blocks.first().expect("blocks on the table").clone();
    let (_, bowl) = found("bowl").into_iter().next().expect("a bowl");
    let boxed = |b: &serde_json::Value| b.to_string().replace(',', ", ");
    let call = |query: &str| format!(r#"{{"name": "2dDetection", "arguments": {{"object": "{query}"}}}}"#);
    let pick = format!(r#"{{"name": "pick", "arguments": {{"object": "{label}", "box": {}}}}}"#, boxed(&bbox));
    let put = format!(
        r#"{{"name": "put", "arguments": {{"object1": "{label}", "object2": "bowl", "box": {}}}}}"#,
        boxed(&bowl)
    );
    let finish = r#"{"name": "taskFinish", "arguments": {}}"#.to_string();
    let model = scripted_full(&task, &[call("block"), pick, call("bowl"), put, finish]);
    assert!(model.feedback[2].starts_with("pick succeeded"), "{}", model.feedback[2]);
    let offers = |step: usize, query: &str| {
        grammar_accepts(&regex_lite_lift(&model.seen[step - 1]), &plain_step("a.", &call(query))).unwrap()
    };
    // Holding the block: the blocks' boxes other than its own are where they were.
    assert!(!offers(3, "block"), "found before the pick, which moved only the block it took");
    for (other, _) in &blocks {
        assert!(!offers(3, other), "{other}: found before the pick");
    }
    assert!(offers(3, "bowl"), "not asked yet");
    // The put moved a block where no box shows it: looking for blocks again is offered; the
    // bowl it went into is where it was.
    assert!(model.feedback[4].starts_with("put succeeded"), "{}", model.feedback[4]);
    assert!(offers(5, "block"), "after the put");
    assert!(!offers(5, "bowl"), "the bowl did not move");
}

#[test]
fn the_object_in_the_gripper_is_not_looked_for() {
    let ok = |skill: &str, result: Option<Value>| lightplanner::Outcome {
        skill: skill.into(),
        status: lightplanner::outcome::Status::Success,
        result,
        feedback: None,
        cause: None,
        violations: vec![],
    };
    let call = |step: usize, skill: &str, args: Value, result: Option<Value>| {
        lightplanner::memory::StepRecord::call(step, skill, args, ok(skill, result))
    };
    let found = serde_json::json!([{"label": "red block", "box": [1, 2, 3, 4]}]);
    let button = serde_json::json!({"object": "button", "box": [5, 6, 7, 8]});
    let mut records = vec![
        call(1, "2dDetection", serde_json::json!({"object": "block"}), Some(found)),
        call(2, "pushButton", button, None),
        call(3, "pick", serde_json::json!({"object": "red block", "box": [1, 2, 3, 4]}), None),
    ];
    records[2].moved.took = Some([1.0, 2.0, 3.0, 4.0]);
    let is_detection = |skill: &str| skill == "2dDetection";
    let refused = |records: &[lightplanner::memory::StepRecord]| {
        lightplanner::planner::refused_queries(records, &is_detection, &[]).map(|(_, q)| q).unwrap_or_default()
    };
    // The press moved something since the look, so what it found may be asked again, but not
    // the block the gripper holds.
    assert_eq!(refused(&records), ["red block"]);
    let put = serde_json::json!({"object1": "red block", "object2": "bowl", "box": [9, 9, 20, 20]});
    records.push(call(4, "put", put, None));
    assert!(refused(&records).is_empty(), "put down: it may be looked for again");
}

#[test]
fn a_query_that_came_back_empty_twice_is_refused_until_something_else_succeeds() {
    let ran = |step: usize, skill: &str, args: Value, ok: bool| {
        use lightplanner::outcome::Status;
        let outcome = lightplanner::Outcome {
            skill: skill.into(),
            status: if ok { Status::Success } else { Status::Failed },
            result: None,
            feedback: (!ok).then(|| "Detection result is empty.".to_string()),
            cause: None,
            violations: vec![],
        };
        lightplanner::memory::StepRecord::call(step, skill, args, outcome)
    };
    let ask = |step: usize, query: &str| ran(step, "2dDetection", serde_json::json!({"object": query}), false);
    let is_detection = |skill: &str| skill == "2dDetection";
    let refused = |records: &[lightplanner::memory::StepRecord]| {
        lightplanner::planner::refused_queries(records, &is_detection, &[]).map(|(_, q)| q).unwrap_or_default()
    };
    let mut records = vec![ask(1, "pressed button")];
    // Once empty may be a fault's: it is asked again.
    assert!(refused(&records).is_empty(), "{:?}", refused(&records));
    records.push(ask(2, "Pressed button"));
    assert_eq!(refused(&records), ["pressed button"]);
    let grammar_refuses = |query: &str, records: &[lightplanner::memory::StepRecord]| {
        lightplanner::queries::is_refused(query, &refused(records))
    };
    assert!(grammar_refuses("pressed button", &records));
    assert!(!grammar_refuses("button", &records), "the kind is another query");
    // An open may uncover it: it is offered again, and refused after two more empty looks.
    records.push(ran(3, "open", serde_json::json!({"object": "drawer", "box": [1, 2, 3, 4]}), true));
    assert!(refused(&records).is_empty());
    records.extend([ask(4, "pressed button"), ask(5, "block"), ask(6, "pressed button")]);
    assert_eq!(refused(&records), ["pressed button"], "\"block\" came back empty once");
}

#[test]
fn a_kind_the_instruction_compares_is_looked_for_again_until_two_of_it_were_found() {
    use lightplanner::queries::compared_kinds;
    assert_eq!(compared_kinds("Press the button, then put the smaller block on the larger block."), ["block"]);
    assert_eq!(compared_kinds("Put the block nearest to the plate in the box."), ["block"]);
    assert_eq!(compared_kinds("Put the second block from the left on the plate."), ["block"]);
    assert!(compared_kinds("Open the drawer, then put the red block in it.").is_empty());
    let look = |labels: &[&str]| {
        let found: Vec<Value> = labels.iter().map(|l| serde_json::json!({"label": l, "box": [1, 2, 3, 4]})).collect();
        let outcome = lightplanner::Outcome {
            skill: "2dDetection".into(),
            status: lightplanner::outcome::Status::Success,
            result: Some(Value::Array(found)),
            feedback: None,
            cause: None,
            violations: vec![],
        };
        vec![lightplanner::memory::StepRecord::call(1, "2dDetection", serde_json::json!({"object": "block"}), outcome)]
    };
    let is_detection = |skill: &str| skill == "2dDetection";
    let compared = ["block".to_string()];
    let refused = |records: &[lightplanner::memory::StepRecord], compared: &[String]| {
        lightplanner::planner::refused_queries(records, &is_detection, compared).map(|(_, q)| q).unwrap_or_default()
    };
    // One block found of two: "the smaller block" cannot be told yet, so "block" is offered.
    assert_eq!(refused(&look(&["blue block"]), &compared), ["blue block"]);
    assert_eq!(refused(&look(&["blue block"]), &[]), ["block", "blue block"], "nothing compared");
    assert_eq!(refused(&look(&["blue block", "green block"]), &compared), ["block", "blue block", "green block"]);
}

#[test]
fn a_verb_of_looking_and_a_state_word_are_no_query() {
    let is_detection = |skill: &str| skill == "2dDetection";
    let instruction = "Open the drawer, find the block in it, release the pressed button, then locate the bowl.";
    let names = lightplanner::queries::query_words(instruction, &[], &is_detection);
    for name in ["drawer", "block", "button", "bowl"] {
        assert!(names.iter().any(|n| n == name), "{name}: {names:?}");
    }
    for word in ["find", "pressed", "locate"] {
        assert!(!names.iter().any(|n| n.split(' ').any(|w| w == word)), "{word}: {names:?}");
    }
}

#[test]
fn the_queries_offered_are_the_names_of_the_instruction_and_of_what_was_found() {
    let instruction = "Put the smallest block on the largest block, then press the red button only.";
    let is_detection = |skill: &str| skill == "2dDetection";
    let names = lightplanner::queries::query_words(instruction, &[], &is_detection);
    for name in ["block", "red button", "button", "red"] {
        assert!(names.iter().any(|n| n == name), "{name}: {names:?}");
    }
    // A comparison is no label's word: the detector finds nothing by it.
    for word in ["put", "press", "the", "on", "then", "only", "block on", "put the", "", "smallest block", "largest"] {
        assert!(!names.iter().any(|n| n == word), "{word:?}: {names:?}");
    }
    let found =
        serde_json::json!([{"label": "Green Cube", "box": [1, 2, 3, 4]}, {"label": "drawer", "box": [5, 6, 7, 8]}]);
    let outcome = lightplanner::Outcome {
        skill: "2dDetection".into(),
        status: lightplanner::outcome::Status::Success,
        result: Some(found),
        feedback: None,
        cause: None,
        violations: vec![],
    };
    let look =
        lightplanner::memory::StepRecord::call(1, "2dDetection", serde_json::json!({"object": "block"}), outcome);
    let names = lightplanner::queries::query_words(instruction, &[look], &is_detection);
    for name in ["green cube", "cube", "drawer", "drawer handle", "handle"] {
        assert!(names.iter().any(|n| n == name), "{name}: {names:?}");
    }
}

#[test]
fn a_later_parts_skill_is_not_offered_before_the_parts_before_it_are_done() {
    let path = repo_root().join("tasks/lightplan-sim/press-then-green-on-blue.json");
    let task = task::Task::load(path.to_str().unwrap()).unwrap();
    assert!(task.spec.instruction.starts_with("Press"), "{}", task.spec.instruction);
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    // The box of the object `label` names, from a detection of `query`.
    let look = |query: &str, label: &str| {
        let seen = robot.call("2dDetection", &serde_json::json!({ "object": query })).unwrap().result.unwrap();
        let found = seen.as_array().unwrap().iter().find(|s| s["label"].as_str().unwrap().contains(label)).cloned();
        let found = found.unwrap_or_else(|| panic!("no {label} in {seen}"));
        (found["label"].as_str().unwrap().to_string(), found["box"].to_string().replace(',', ", "))
    };
    let (button, button_box) = look("button", "button");
    // The block the put moves: a pick of another is not offered.
    let (block, block_box) = look("block", "green");
    let call = |query: &str| format!(r#"{{"name": "2dDetection", "arguments": {{"object": "{query}"}}}}"#);
    let press = format!(r#"{{"name": "pushButton", "arguments": {{"object": "{button}", "box": {button_box}}}}}"#);
    let pick = format!(r#"{{"name": "pick", "arguments": {{"object": "{block}", "box": {block_box}}}}}"#);
    let finish = r#"{"name": "taskFinish", "arguments": {}}"#.to_string();
    let model = scripted_full(&task, &[call("button"), call("block"), press.clone(), call("plate"), finish]);
    let offers = |step: usize, call: &str| {
        grammar_accepts(&regex_lite_lift(&model.seen[step - 1]), &plain_step("a.", call)).unwrap()
    };
    assert!(offers(3, &press), "the press is the first part");
    assert!(!offers(3, &pick), "the put's pick waits for the press:\n{}", model.seen[2]);
    assert!(model.feedback[3].starts_with("pushButton succeeded"), "{}", model.feedback[3]);
    assert!(offers(4, &pick), "pressed: the pick is offered");
}

#[test]
fn a_pick_and_a_put_take_only_the_boxes_the_next_part_names() {
    let path = repo_root().join("tasks/lightplan-sim/leftmost-on-rightmost-smallest-on-plate.json");
    let task = task::Task::load(path.to_str().unwrap()).unwrap();
    assert!(task.spec.instruction.starts_with("Put the leftmost block on the rightmost block"));
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    let seen = robot.call("2dDetection", &serde_json::json!({"object": "block"})).unwrap().result.unwrap();
    let centre = |b: &Value| (b[0].as_f64().unwrap() + b[2].as_f64().unwrap()) / 2.0;
    let mut blocks: Vec<(String, Value)> =
        seen.as_array().unwrap().iter().map(|d| (d["label"].as_str().unwrap().to_string(), d["box"].clone())).collect();
    blocks.sort_by(|a, b| centre(&a.1).total_cmp(&centre(&b.1)));
    assert!(blocks.len() >= 3, "{blocks:?}");
    let boxed = |b: &Value| b.to_string().replace(',', ", ");
    let pick = |(label, bbox): &(String, Value)| {
        format!(r#"{{"name": "pick", "arguments": {{"object": "{label}", "box": {}}}}}"#, boxed(bbox))
    };
    let (left, right) = (&blocks[0], &blocks[blocks.len() - 1]);
    let put = |(label, bbox): &(String, Value)| {
        format!(
            r#"{{"name": "put", "arguments": {{"object1": "{}", "object2": "{label}", "box": {}}}}}"#,
            left.0,
            boxed(bbox)
        )
    };
    let detect = r#"{"name": "2dDetection", "arguments": {"object": "block"}}"#.to_string();
    let finish = r#"{"name": "taskFinish", "arguments": {}}"#.to_string();
    let model = scripted_full(&task, &[detect, pick(left), put(right), finish]);
    let offers = |step: usize, call: &str| {
        grammar_accepts(&regex_lite_lift(&model.seen[step - 1]), &plain_step("a.", call)).unwrap()
    };
    assert!(offers(2, &pick(left)), "the leftmost block:\n{}", model.seen[1]);
    for other in &blocks[1..] {
        assert!(!offers(2, &pick(other)), "{}: not the leftmost block", other.0);
    }
    assert!(model.feedback[2].starts_with("pick succeeded"), "{}", model.feedback[2]);
    assert!(offers(3, &put(right)), "the rightmost block:\n{}", model.seen[2]);
    for other in &blocks[1..blocks.len() - 1] {
        assert!(!offers(3, &put(other)), "{}: not the rightmost block", other.0);
    }
}

#[test]
fn a_put_waits_for_a_box_of_the_place_the_next_part_names() {
    let path = repo_root().join("tasks/lightplan-sim/blue-on-red-green-on-plate.json");
    let task = task::Task::load(path.to_str().unwrap()).unwrap();
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    let found = |query: &str| -> BTreeMap<String, String> {
        let seen = robot.call("2dDetection", &serde_json::json!({"object": query})).unwrap().result.unwrap();
        let boxed = |b: &Value| b.to_string().replace(',', ", ");
        seen.as_array().unwrap().iter().map(|d| (d["label"].as_str().unwrap().to_string(), boxed(&d["box"]))).collect()
    };
    let (blocks, plates) = (found("block"), found("plate"));
    let (blue, red, green, yellow) =
        (&blocks["blue block"], &blocks["red block"], &blocks["green block"], &blocks["yellow block"]);
    let pick =
        |label: &str, bbox: &str| format!(r#"{{"name": "pick", "arguments": {{"object": "{label}", "box": {bbox}}}}}"#);
    let put = |held: &str, place: &str, bbox: &str| {
        format!(r#"{{"name": "put", "arguments": {{"object1": "{held}", "object2": "{place}", "box": {bbox}}}}}"#)
    };
    let detect = |query: &str| format!(r#"{{"name": "2dDetection", "arguments": {{"object": "{query}"}}}}"#);
    let calls = [
        detect("block"),
        pick("blue block", blue),
        put("blue block", "red block", red),
        pick("green block", green),
        detect("plate"),
        put("green block", "plate", &plates["plate"]),
        r#"{"name": "taskFinish", "arguments": {}}"#.to_string(),
    ];
    let model = scripted_full(&task, &calls);
    let offers = |step: usize, call: &str| {
        grammar_accepts(&regex_lite_lift(&model.seen[step - 1]), &plain_step("a.", call)).unwrap()
    };
    // Holding the green block, the plate not yet detected: no put at all, only a look.
    assert!(!offers(5, &put("green block", "yellow block", yellow)), "a put elsewhere:\n{}", model.seen[4]);
    assert!(!offers(5, &put("green block", "blue block", blue)), "a put elsewhere");
    assert!(offers(5, &detect("plate")), "{}", model.seen[4]);
    // Once its box is in memory the put on the plate is offered, and still none elsewhere.
    assert!(offers(6, &put("green block", "plate", &plates["plate"])), "{}", model.seen[5]);
    assert!(!offers(6, &put("green block", "yellow block", yellow)));
}

#[test]
fn finishing_waits_for_the_instructions_parts_and_is_then_all_that_is_offered() {
    let task = task::Task::load("pick-largest-block").unwrap();
    let look = serde_json::json!({"object": "block"});
    let seen = task.sim_robot("ur3-tabletop", 0).unwrap().call("2dDetection", &look).unwrap().result.unwrap();
    // The largest by box area: a pick of another is not offered.
    let area = |s: &&Value| {
        let b: Vec<f64> = s["box"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        (b[2] - b[0]) * (b[3] - b[1])
    };
    let first = seen.as_array().unwrap().iter().max_by(|a, b| area(a).total_cmp(&area(b))).unwrap();
    let bbox = first["box"].to_string().replace(',', ", ");
    let detect = r#"{"name": "2dDetection", "arguments": {"object": "block"}}"#;
    let pick = format!(r#"{{"name": "pick", "arguments": {{"object": {}, "box": {bbox}}}}}"#, first["label"]);
    let finish = r#"{"name": "taskFinish", "arguments": {}}"#;
    let replies: Vec<&'static str> =
        [detect, &pick, finish].iter().map(|r| &*Box::leak(plain_step("a.", r).into_boxed_str())).collect();
    let mut model = Grammars { replies, seen: vec![], feedback: vec![] };
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    let opts = RunOptions { constrain: Constrain::Full, ..options(&task, MemoryMode::Compact) };
    Planner::new(&robot, &task, opts, None).run(&mut model, &mut Recorder::default()).unwrap();
    let offers = |step: usize, call: &str| {
        grammar_accepts(&regex_lite_lift(&model.seen[step - 1]), &plain_step("a.", call)).unwrap()
    };
    assert!(offers(2, &pick) && !offers(2, finish), "looked, nothing picked: the pick is offered, finishing is not");
    assert!(model.feedback[2].starts_with("pick succeeded"), "{}", model.feedback[2]);
    let elsewhere = r#"{"name": "2dDetection", "arguments": {"object": "bowl"}}"#;
    assert!(offers(3, finish) && !offers(3, elsewhere), "picked, as the task asks: finishing is all that is left");
}

#[test]
fn a_press_that_succeeded_is_not_offered_again_on_that_button_while_only_detections_ran() {
    let path = repo_root().join("tasks/lightplan-sim/press-red-button.json");
    let mut task = task::Task::load(path.to_str().unwrap()).unwrap();
    // An instruction that does not read as parts: a press does not leave finishing alone.
    task.spec.instruction = "Press the red button and look at it.".into();
    let look = serde_json::json!({"object": "red button"});
    let seen = task.sim_robot("ur3-tabletop", 0).unwrap().call("2dDetection", &look).unwrap().result.unwrap();
    let button = seen.as_array().unwrap().iter().find(|d| d["label"] == "red button").expect("a red button");
    let detect = r#"{"name": "2dDetection", "arguments": {"object": "red button"}}"#;
    let bbox = button["box"].to_string().replace(',', ", ");
    let press = format!(r#"{{"name": "pushButton", "arguments": {{"object": "red button", "box": {bbox}}}}}"#);
    let finish = r#"{"name": "taskFinish", "arguments": {}}"#;
    let words = |call: &str| match call {
        c if c.contains("pushButton") => "press it.",
        c if c.contains("taskFinish") => "call taskFinish: done.",
        c if c.contains("\"button\"") => "detect \"button\" now.",
        _ => "detect \"red button\" again.",
    };
    let replies: Vec<&'static str> = [detect, &press, detect, finish]
        .iter()
        .map(|r| &*Box::leak(bound_step("a.", "Press the red button and look at it", words(r), r).into_boxed_str()))
        .collect();
    let mut model = Grammars { replies, seen: vec![], feedback: vec![] };
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    Planner::new(&robot, &task, options(&task, MemoryMode::Compact), None)
        .run(&mut model, &mut Recorder::default())
        .unwrap();
    let offers = |step: usize, call: &str| {
        let reply = bound_step(&model.feedback[step - 1], "Press the red button and look at it", words(call), call);
        grammar_accepts(&regex_lite_lift(&model.seen[step - 1]), &reply).unwrap()
    };
    assert!(offers(2, &press), "the first press is offered:\n{}", model.seen[1]);
    assert!(model.feedback[2].starts_with("pushButton succeeded"), "{}", model.feedback[2]);
    assert!(!offers(4, &press), "pressed, then only looked: the same press again is not offered");
    let elsewhere = r#"{"name": "2dDetection", "arguments": {"object": "button"}}"#;
    assert!(offers(4, finish) && offers(4, elsewhere), "finishing and looking stay offered");
    assert!(!offers(4, detect), "but not the query that just found the button");
    // A press moves nothing seen: what a look found before it is still where it was.
    assert!(!offers(3, detect), "pressed: the query that found the button is not offered again after it");
    assert!(offers(3, elsewhere), "another query is");
}

#[test]
fn the_bound_grammar_forces_the_hosts_feedback_line() {
    let mut task = task::Task::load("pick-largest-block").unwrap();
    // An instruction of no skill's verb: finishing after a look is the model's choice.
    task.spec.instruction = "Look at the largest block.".into();
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    let detect = r#"{"name": "2dDetection", "arguments": {"object": "block"}}"#;
    let finish = r#"{"name": "taskFinish", "arguments": {}}"#;
    let goal = "Look at the largest block";
    let words = |call: &str| if call == detect { "detect \"block\" first." } else { "call taskFinish: done." };
    let replies = vec![
        &*Box::leak(bound_step("a.", goal, words(detect), detect).into_boxed_str()),
        &*Box::leak(bound_step("a.", goal, words(finish), finish).into_boxed_str()),
    ];
    let mut model = Grammars { replies, seen: vec![], feedback: vec![] };
    let opts = options(&task, MemoryMode::Compact);
    assert_eq!(opts.constrain, Constrain::Bound, "bound is the default");
    Planner::new(&robot, &task, opts, None).run(&mut model, &mut Recorder::default()).unwrap();
    assert_eq!(model.feedback[0], "nothing has been done yet.");
    assert!(model.feedback[1].starts_with("the detection succeeded and found "), "{}", model.feedback[1]);
    // Step 1 detects (nothing has run, so it cannot finish); step 2 finishes.
    for ((lark, feedback), call) in model.seen.iter().zip(&model.feedback).zip([detect, finish]) {
        let lark = regex_lite_lift(lark);
        let accepts = |reply: &str| grammar_accepts(&lark, reply).unwrap();
        assert!(accepts(&bound_step(feedback, goal, words(call), call)), "{feedback}\n{lark}");
        assert!(!accepts(&bound_step("pick succeeded.", goal, words(call), call)), "another feedback line");
        // What is left of the task is the host's too.
        assert!(!accepts(&bound_step(feedback, "Look at the smallest block", words(call), call)), "another task");
        assert!(!accepts(&plain_step(feedback, call)), "a goal of the model's own words");
    }
    let first = regex_lite_lift(&model.seen[0]);
    assert!(
        !grammar_accepts(&first, &bound_step(&model.feedback[0], goal, words(finish), finish)).unwrap(),
        "a finish before anything ran"
    );
}

/// What the planner tells a step beyond the boxes: the last feedback, the queries refused
/// since the last move, the task.
#[derive(Clone, Copy, Default)]
struct Told<'a> {
    feedback: Option<&'a str>,
    looked: Option<Queries<'a>>,
    task: Option<&'a str>,
}

/// The tabletop pack's step grammar over [`blocks`], with the feasibility check and the held
/// object given.
fn tabletop_step(constrain: Constrain, feasible: &dyn Fn(&str, Option<&str>) -> bool, held: Option<&str>) -> String {
    tabletop_grammar(constrain, feasible, held, Told::default())
}

/// [`tabletop_step`] with what the planner told the step.
fn tabletop_grammar(
    constrain: Constrain,
    feasible: &dyn Fn(&str, Option<&str>) -> bool,
    held: Option<&str>,
    told: Told<'_>,
) -> String {
    let (_, tools, sources) = packs().into_iter().find(|(name, ..)| name == "tabletop").expect("the tabletop pack");
    let lookup = |skill: &str| sources.get(skill).cloned().unwrap_or_default();
    let candidates = blocks();
    let inputs = StepInputs {
        tools: &tools,
        sources: &lookup,
        candidates: &candidates,
        bounds: unbounded(),
        facts: None,
        feasible,
        held,
        feedback: told.feedback,
        looked: told.looked,
        task: told.task,
    };
    grammar::build(constrain, Style::Native { reasoning: true }, &inputs).expect("a grammar unless off")
}

#[test]
fn the_bound_grammar_ties_the_call_to_the_step_the_goal_announces() {
    // No drawer is detected: `open` has nothing to act on; the bowl cannot be picked.
    let feasible = |skill: &str, label: Option<&str>| match (skill, label) {
        ("open" | "close", Some(label)) => label.contains("drawer"),
        ("pick", Some(label)) => label.contains("block"),
        _ => true,
    };
    let bound = tabletop_step(Constrain::Bound, &feasible, None);
    let accepts = |goal: &str, parameters: &str, call: &str| {
        let text = format!("Feedback: x.\nGoal: {goal}\nParameters: {parameters}\n[action]{call}[/action]");
        grammar_accepts(&bound, &text).unwrap_or_else(|e| panic!("{e}\n{bound}"))
    };
    let detect = r#"{"name": "2dDetection", "arguments": {"object": "drawer"}}"#;
    let red = r#"{"name": "pick", "arguments": {"object": "red block", "box": [10, 20, 40, 50]}}"#;
    let task = "Put the red block in the drawer";
    let detecting = format!("{task}; next I detect \"drawer\" to get the boxes I need.");
    assert!(accepts(&detecting, "the query is \"drawer\".", detect), "{bound}");
    assert!(!accepts(&detecting, "the query is \"drawer\".", red), "a pick after a goal that detects");
    let opening = format!("{task}; next I open the drawer.");
    assert!(!accepts(&opening, "its box.", detect), "a step the robot cannot take now is not announced");
    assert!(!accepts(&opening, "its box.", red));
    // A skill's words glued to others announce it too (the 1.5B, masked off them, wrote "next
    // I pick." and put, "openthe drawer" and picked).
    assert!(accepts(&format!("{task}; next I pick."), "its box.", red));
    assert!(!accepts(&format!("{task}; next I pick."), "the query is \"drawer\".", detect));
    assert!(!accepts(&format!("{task}; next I pickup, put and detect."), "the query is \"drawer\".", detect));
    assert!(!accepts(&format!("{task}; next I openthe drawer."), "its box.", detect));
    assert!(!accepts(&format!("{task}; next I openthe drawer."), "its box.", red));
    assert!(!accepts(&format!("{task}; next I Open the drawer."), "its box.", red));
    // A goal that names a remembered object gets the writer's line and that object's box.
    let picking = format!("{task}; next I pick the red block.");
    assert!(accepts(&picking, "the red block's box is [10, 20, 40, 50].", red));
    assert!(!accepts(&picking, "the red block's box is [10, 20, 40, 50].", detect));
    // More words after the object still name it.
    let loosely = format!("{task}; next I pick up the red block and put it away.");
    assert!(accepts(&loosely, "the red block's box is [10, 20, 40, 50].", red));
    assert!(!accepts(&loosely, "its box.", red), "a parameter line of its own");
    assert!(!accepts(&loosely, "the query is \"drawer\".", detect), "a detection after a goal that picks");
    // A goal line without the writer's "; next I " leaves the call free; after it, the words
    // are a feasible skill's (the 1.5B wrote "try to detect" and put, "must detect" and finished).
    assert!(accepts("I need the drawer first.", "the query is \"drawer\".", detect));
    for other in ["need to look.", "try to detect \"drawer\".", "must detect \"drawer\"."] {
        let goal = format!("{task}; next I {other}");
        assert!(!accepts(&goal, "the query is \"drawer\".", detect), "{other}");
        assert!(!accepts(&goal, "its box.", red), "{other}");
    }
}

#[test]
fn under_bound_a_put_names_no_place_of_the_task_memory_holds_no_box_of() {
    let task = "Put the red block on the plate, then put the green block in the bowl";
    let told = Told { feedback: Some("pick succeeded."), task: Some(task), ..Told::default() };
    let feasible = |skill: &str, label: Option<&str>| skill != "pick" || label.is_none();
    let lark = tabletop_grammar(Constrain::Bound, &feasible, Some("red block"), told);
    let accepts = |words: &str, parameters: &str, call: &str| {
        let reply = format!(
            "Feedback: pick succeeded.\nGoal: {task}; next I {words}\nParameters: {parameters}\n[action]{call}[/action]"
        );
        grammar_accepts(&lark, &reply).unwrap_or_else(|e| panic!("{e}\n{lark}"))
    };
    let put = |object2: &str, bbox: &str| {
        format!(r#"{{"name": "put", "arguments": {{"object1": "red block", "object2": "{object2}", "box": {bbox}}}}}"#)
    };
    let on_bowl = put("bowl", "[500, 300, 580, 380]");
    let on_yellow = put("yellow block", "[300, 20, 400, 120]");
    // The plate was never detected: a put that names it as its place is not offered.
    for call in [&on_bowl, &on_yellow] {
        assert!(!accepts("put the red block on the plate.", "its box.", call), "{lark}");
        assert!(!accepts("put the red block on top of the plate.", "its box.", call));
        assert!(!accepts("Put the red block onto the big plate", "its box.", call));
    }
    // A place memory holds, in the writer's words or the model's own, gets its box.
    let bowl_line = "the bowl's box is [500, 300, 580, 380].";
    for placing in ["on or into", "in", "into", "on", "onto"] {
        assert!(accepts(&format!("put the red block {placing} the bowl."), bowl_line, &on_bowl), "{placing}");
    }
    assert!(!accepts("put the red block in the bowl.", bowl_line, &on_yellow), "the bowl named, another box");
    // Another place memory holds is the model's choice.
    let yellow_line = "the yellow block's box is [300, 20, 400, 120].";
    assert!(accepts("put the red block on the yellow block.", yellow_line, &on_yellow));
    // A put that names no place leaves the call free; looking for the plate is offered.
    assert!(accepts("put the red block down.", "its box.", &on_yellow));
    // It names the block the gripper holds, and no other (the 1.5B, holding the pink block,
    // said it put the black one and put the pink one there).
    assert!(!accepts("put it down.", "its box.", &on_yellow), "the held block unnamed");
    assert!(!accepts("put the green block on the yellow block.", yellow_line, &on_yellow), "another block");
    assert!(accepts("put the Red Block on the yellow block.", yellow_line, &on_yellow), "any letter case");
    assert!(!accepts("put the red blocks on the yellow block.", yellow_line, &on_yellow), "more letters");
    let detect = r#"{"name": "2dDetection", "arguments": {"object": "plate"}}"#;
    assert!(accepts("detect \"plate\" to get the boxes I need.", "the query is \"plate\".", detect));
    // A goal line does not run on into the parameter line or the call (the 0.5B did, until the
    // line's bound cut it and an arbitrary branch's box followed).
    let ran_on = "put the red block on the yellow block. Parameters: the yellow block's box is [300, 20, 400, 120].";
    assert!(!accepts(ran_on, yellow_line, &on_yellow), "Parameters: in the goal line");
    assert!(!accepts("put the red block on the yellow block. action]{", yellow_line, &on_yellow), "the call in it");
    assert!(!accepts("detect \"plate\". Parameters: the query is \"plate\".", "the query is \"plate\".", detect));
}

#[test]
fn under_bound_a_put_names_no_kind_of_place_it_may_not_put_on_now() {
    // The next part puts on a block: the bowl, in memory, is no place for this put.
    let task = "Put the red block on the largest block, then put the green block in the bowl";
    let told = Told { feedback: Some("pick succeeded."), task: Some(task), ..Told::default() };
    let feasible = |skill: &str, label: Option<&str>| match (skill, label) {
        ("pick", Some(_)) => false,
        ("put", Some(label)) => label.ends_with("block"),
        _ => true,
    };
    let lark = tabletop_grammar(Constrain::Bound, &feasible, Some("red block"), told);
    let accepts = |words: &str, parameters: &str, call: &str| {
        let reply = format!(
            "Feedback: pick succeeded.\nGoal: {task}; next I {words}\nParameters: {parameters}\n[action]{call}[/action]"
        );
        grammar_accepts(&lark, &reply).unwrap_or_else(|e| panic!("{e}\n{lark}"))
    };
    let on_yellow = r#"{"name": "put", "arguments": {"object1": "red block", "object2": "yellow block", "box": [300, 20, 400, 120]}}"#;
    assert!(!accepts("put the red block in the bowl.", "its box.", on_yellow), "{lark}");
    assert!(!accepts("put the red block on top of the big bowl", "its box.", on_yellow));
    assert!(!accepts("put the red block in the bowl (detect again to act on it).", "its box.", on_yellow));
    assert!(accepts("put the red block on the yellow block (detect again to act on it).", "its box.", on_yellow));
    let yellow_line = "the yellow block's box is [300, 20, 400, 120].";
    assert!(accepts("put the red block on the yellow block.", yellow_line, on_yellow), "{lark}");
    assert!(
        accepts("put the red block down.", "its box.", on_yellow),
        "no place named: the call is bound by the robot"
    );
}

#[test]
fn a_put_names_no_place_by_the_words_the_task_gives_the_object_it_moves() {
    let feasible = |skill: &str, label: Option<&str>| skill != "pick" || label.is_none();
    let accepts = |task: &str, held: &str, words: &str, parameters: &str, call: &str| {
        let told = Told { feedback: Some("pick succeeded."), task: Some(task), ..Told::default() };
        let lark = tabletop_grammar(Constrain::Bound, &feasible, Some(held), told);
        let reply = format!(
            "Feedback: pick succeeded.\nGoal: {task}; next I {words}\nParameters: {parameters}\n[action]{call}[/action]"
        );
        grammar_accepts(&lark, &reply).unwrap_or_else(|e| panic!("{e}\n{lark}"))
    };
    let put = |held: &str, object2: &str, bbox: &str| {
        format!(r#"{{"name": "put", "arguments": {{"object1": "{held}", "object2": "{object2}", "box": {bbox}}}}}"#)
    };
    // Holding the smallest block, the 1.5B said it put it "on or into the smallest block" and
    // put it on the smallest one left.
    let task = "Put the smallest block on the largest block, then put the leftmost block in the bowl";
    let on_yellow = put("green block", "yellow block", "[300, 20, 400, 120]");
    let on_red = put("green block", "red block", "[10, 20, 40, 50]");
    for call in [&on_yellow, &on_red] {
        for words in ["put the green block on or into the smallest block.", "put the green block on the Smallest block"]
        {
            assert!(!accepts(task, "green block", words, "its box.", call), "{words}");
        }
    }
    let largest = "put the green block on or into the largest block.";
    let comparison = "by area the yellow block is the largest (area 10000): box [300, 20, 400, 120].";
    assert!(accepts(task, "green block", largest, comparison, &on_yellow));
    assert!(!accepts(task, "green block", largest, comparison, &on_red), "the largest is the yellow block");
    // A place named "it" may be the object an earlier part moved, by its words.
    let task = "Put the smallest block in the bowl, then put the largest block on it";
    let on_green = put("yellow block", "green block", "[150, 20, 170, 40]");
    let smallest = "by area the green block is the smallest (area 400): box [150, 20, 170, 40].";
    assert!(accepts(task, "yellow block", "put the yellow block on the smallest block.", smallest, &on_green));
}

#[test]
fn a_put_names_the_object_the_gripper_holds() {
    let holding = |held: Option<&str>| tabletop_step(Constrain::Full, &|_, _| true, held);
    let put = |object1: &str| {
        reply(&format!(
            r#"{{"name": "put", "arguments": {{"object1": "{object1}", "object2": "bowl", "box": [500, 300, 580, 380]}}}}"#
        ))
    };
    let held = holding(Some("green block"));
    assert!(grammar_accepts(&held, &put("green block")).unwrap(), "{held}");
    assert!(!grammar_accepts(&held, &put("red block")).unwrap(), "another block than the one held");
    // Unknown to the host: any name, as the schema allows.
    assert!(grammar_accepts(&holding(None), &put("red block")).unwrap());
}

#[test]
fn under_bound_a_refused_query_is_neither_announced_nor_called() {
    let asked = vec!["block".to_string(), "red block".to_string()];
    let task = "Put the red block in the bowl";
    let feedback = "the detection succeeded and found 2: red block, blue block.";
    let looked = Queries { skill: "2dDetection", refused: &asked, allowed: None };
    let told = Told { feedback: Some(feedback), looked: Some(looked), task: Some(task) };
    let lark = tabletop_grammar(Constrain::Bound, &|_, _| true, None, told);
    let accepts = |words: &str, query: &str| {
        let call = format!(r#"{{"name": "2dDetection", "arguments": {{"object": "{query}"}}}}"#);
        let reply = bound_step(feedback, task, words, &call);
        grammar_accepts(&lark, &reply).unwrap_or_else(|e| panic!("{e}\n{lark}"))
    };
    assert!(accepts("detect \"bowl\" to get the boxes I need.", "bowl"), "{lark}");
    assert!(!accepts("detect \"block\" to get the boxes I need.", "block"), "the refused query");
    assert!(!accepts("detect \"Block\" to get the boxes I need.", "bowl"), "announced in another case");
    assert!(!accepts("detect \"bowl\" to get the boxes I need.", "block"), "called under another goal");
    assert!(!accepts("detect \"block to get the boxes I need\".", "block to get the boxes I need"), "more words");
    assert!(accepts("detect \"bloc\" to get the boxes I need.", "bloc"), "another query, however close");
    // Under bound a query is one of the names the instruction and the detections give.
    let allowed: Vec<String> = ["block", "red block", "bowl", "red cube"].map(String::from).to_vec();
    let looked = Queries { skill: "2dDetection", refused: &asked, allowed: Some(&allowed) };
    let named = tabletop_grammar(Constrain::Bound, &|_, _| true, None, Told { looked: Some(looked), ..told });
    let names = |query: &str| {
        let call = format!(r#"{{"name": "2dDetection", "arguments": {{"object": "{query}"}}}}"#);
        grammar_accepts(&named, &bound_step(feedback, task, "detect it now.", &call)).unwrap()
    };
    assert!(names("bowl") && names("red cube"), "{named}");
    // A quoted query is one of them, and the call asks it after the writer's parameter line.
    let quoted = |words: &str, parameters: &str, query: &str| {
        let call = format!(r#"{{"name": "2dDetection", "arguments": {{"object": "{query}"}}}}"#);
        let reply = format!(
            "Feedback: {feedback}\nGoal: {task}; next I {words}\nParameters: {parameters}\n[action]{call}[/action]"
        );
        grammar_accepts(&named, &reply).unwrap()
    };
    let bowl = "the query is \"bowl\".";
    assert!(quoted("detect \"bowl\" to get the boxes I need.", bowl, "bowl"), "{named}");
    assert!(quoted("Detect \"Bowl\".", bowl, "bowl"), "either case of the first letter");
    assert!(!quoted("detect \"bOwl\".", bowl, "bowl"), "the rest as offered");
    assert!(!quoted("detect \"bowl\" to get the boxes I need.", bowl, "red cube"), "another query called");
    assert!(!quoted("detect \"bowl\" to get the boxes I need.", "its box.", "bowl"), "a parameter line of its own");
    assert!(
        !quoted("detect \"coffee streak\" to get the boxes I need.", "the query is \"coffee streak\".", "bowl"),
        "no name given"
    );
    assert!(!quoted("detect \"bowl, cube\".", "the query is \"bowl, cube\".", "bowl"), "no list");
    assert!(!names("bottle") && !names("bloc"), "no name the task or a detection gives");
    assert!(!names("block") && !names("red block"), "a name given, but refused");
    // The first words of a refused label look for less of it.
    assert!(!accepts("detect \"red\" to get the boxes I need.", "bowl"), "announced: the start of \"red block\"");
    assert!(!accepts("detect \"bowl\" to get the boxes I need.", "Red"), "called: the start of \"red block\"");
    assert!(accepts("detect \"red cube\" to get the boxes I need.", "red cube"), "other words after it");
}

#[test]
fn under_bound_more_words_after_an_object_still_name_it_but_not_as_a_shorter_name() {
    let (_, tools, sources) = packs().into_iter().find(|(name, ..)| name == "tabletop").expect("the tabletop pack");
    let lookup = |skill: &str| sources.get(skill).cloned().unwrap_or_default();
    let at = |label: &str, bbox: [f64; 4]| Candidate { label: label.into(), bbox, step: 1, latest: true };
    let seen = vec![
        at("red block", [10.0, 20.0, 40.0, 50.0]),
        at("yellow block", [300.0, 300.0, 340.0, 340.0]),
        at("drawer", [0.0, 0.0, 100.0, 100.0]),
        at("drawer handle", [280.0, 280.0, 360.0, 360.0]),
    ];
    let inputs = StepInputs {
        tools: &tools,
        sources: &lookup,
        candidates: &seen,
        bounds: unbounded(),
        facts: None,
        feasible: &|skill, label| skill != "pick" || label.is_none_or(|l| l.ends_with("block")),
        held: None,
        feedback: None,
        looked: None,
        task: None,
    };
    let lark = grammar::build(Constrain::Bound, Style::Native { reasoning: true }, &inputs).unwrap();
    let picks = lightplanner::reasoning::goal_picks(&seen);
    let line = |phrase: &str| picks.iter().find(|p| p.phrase == phrase).expect(phrase).parameters.clone();
    let pick =
        |label: &str, bbox: &str| format!(r#"{{"name": "pick", "arguments": {{"object": "{label}", "box": {bbox}}}}}"#);
    let red = pick("red block", "[10, 20, 40, 50]");
    let yellow = pick("yellow block", "[300, 300, 340, 340]");
    let accepts = |words: &str, parameters: &str, call: &str| {
        let text =
            format!("Feedback: x.\nGoal: Pick it; next I {words}\nParameters: {parameters}\n[action]{call}[/action]");
        grammar_accepts(&lark, &text).unwrap_or_else(|e| panic!("{e}\n{lark}"))
    };
    let near_drawer = line("block nearest to the drawer");
    let near_handle = line("block nearest to the drawer handle");
    assert!(accepts("pick the block nearest to the drawer, then put it away.", &near_drawer, &red), "{lark}");
    assert!(accepts("pick up the block nearest to the drawer handle.", &near_handle, &yellow));
    assert!(!accepts("pick up the block nearest to the drawer handle.", &near_drawer, &red), "the shorter name");
    assert!(accepts("pick the red blocks.", "its box.", &yellow), "more letters are another name: the call is free");
}
