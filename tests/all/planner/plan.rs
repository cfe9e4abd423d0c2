//! The plan written first (`--plan on`): shown in memory and ticked as its subgoals succeed,
//! re-written when the model's Feedback line asks, replayed from a trace in its place.

use super::*;
use lightplanner::model::Purpose;
use lightplanner::model::replay::ReplayModel;

/// Plans for plan requests, steps for steps, each from its own list.
struct Planning {
    plans: Vec<&'static str>,
    steps: Vec<&'static str>,
    asked: Vec<(Purpose, usize)>,
}

impl Model for Planning {
    fn spec(&self) -> String {
        "planning".into()
    }
    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        self.asked.push((request.purpose, request.step));
        let list = if request.purpose == Purpose::Plan { &mut self.plans } else { &mut self.steps };
        if list.is_empty() {
            return Err(ModelError::GaveUp("nothing left".into()));
        }
        let text = list.remove(0).to_string();
        on_token(&text);
        Ok(Reply { text, ..Default::default() })
    }
}

const DETECT: &str = "Feedback: nothing yet.\nGoal: boxes.\nParameters: block.\n[action]{\"name\": \"2dDetection\", \"arguments\": {\"object\": \"block\"}}[/action]";
const FINISH: &str =
    "Feedback: done.\nGoal: finish.\nParameters: none.\n[action]{\"name\": \"taskFinish\", \"arguments\": {}}[/action]";

/// `model` on `pick-largest-block` at seed 0 with `--plan on`; every event recorded.
fn planned(model: &mut Planning) -> Recorder {
    let task = Task::load("pick-largest-block").unwrap();
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    let mut opts = options(&task, MemoryMode::Compact);
    opts.plan = true;
    let mut recorder = Recorder::default();
    Planner::new(&robot, &task, opts, None).run(model, &mut recorder).unwrap();
    recorder
}

#[test]
fn the_plan_is_written_before_step_one_and_shown_ticked_in_memory() {
    let mut model = Planning {
        plans: vec!["Plan:\n1. 2dDetection block\n2. pick largest block\n3. taskFinish"],
        steps: vec![DETECT, FINISH],
        asked: vec![],
    };
    let recorder = planned(&mut model);
    assert_eq!(model.asked, [(Purpose::Plan, 1), (Purpose::Step, 1), (Purpose::Step, 2)]);
    let first = recorder.memory_at(1);
    assert!(first.contains("\nPlan ([x] done):\n1. [ ] 2dDetection block  <- next\n"), "{first}");
    let second = recorder.memory_at(2);
    assert!(second.contains("1. [x] 2dDetection block\n2. [ ] pick largest block  <- next\n"), "{second}");
}

#[test]
fn a_feedback_line_that_asks_to_replan_gets_a_new_plan_before_the_next_step() {
    let replan = "Feedback: replan: the blocks are not where I thought.\nGoal: boxes.\nParameters: block.\n[action]{\"name\": \"2dDetection\", \"arguments\": {\"object\": \"block\"}}[/action]";
    let mut model = Planning {
        plans: vec!["Plan:\n1. 2dDetection block\n2. taskFinish", "Plan:\n1. pick largest block\n2. taskFinish"],
        steps: vec![replan, FINISH],
        asked: vec![],
    };
    let recorder = planned(&mut model);
    assert_eq!(model.asked, [(Purpose::Plan, 1), (Purpose::Step, 1), (Purpose::Plan, 2), (Purpose::Step, 2)]);
    assert!(recorder.memory_at(2).contains("\nPlan ([x] done):\n1. [ ] pick largest block  <- next\n"));
}

#[test]
fn a_reply_without_a_plan_leaves_the_run_without_one() {
    let mut model = Planning { plans: vec!["I would rather not."], steps: vec![DETECT, FINISH], asked: vec![] };
    let recorder = planned(&mut model);
    assert!(!recorder.memory_at(1).contains("Plan ("));
    assert!(recorder.events.iter().any(|e| matches!(e, Event::Plan { subgoals: 0, .. })));
}

#[test]
fn a_planned_run_replays_from_its_trace() {
    let dir = tempfile::tempdir().unwrap();
    let task = Task::load("stack-red-on-blue").unwrap();
    let recorded = dir.path().join("planned.jsonl");
    let run = |robot: &Robot, model: &mut dyn Model, trace: &Path| {
        let mut opts = options(&task, MemoryMode::Compact);
        opts.seed = 1;
        opts.plan = true;
        Planner::new(robot, &task, opts, Some(TraceWriter::create(trace).unwrap()))
            .run(model, &mut Recorder::default())
            .unwrap()
    };
    let robot = task.sim_robot("ur3-tabletop", 1).unwrap();
    let mut scripted =
        lightplanner::model::scripted::ScriptedModel::new(&task, Box::new(lightplanner::oracle::SimTruth(&robot)));
    let first = run(&robot, &mut scripted, &recorded);
    assert!(first.success);
    let robot = task.sim_robot("ur3-tabletop", 1).unwrap();
    let mut replay = ReplayModel::open(&recorded).unwrap();
    let again = run(&robot, &mut replay, &dir.path().join("again.jsonl"));
    assert_eq!((again.success, again.steps), (first.success, first.steps));
}
