//! The eight tabletop skills. Each arguments struct is the skill's LLM signature: its doc
//! comments become the schema descriptions the planner shows the model.

use crate::motion::{
    Failure, approach, check_with_evaluator, move_to, point_at_centre, recover, retreat, with_evaluation,
};
use lightplanner_sdk::{ObjectName, Outcome, PixelBox, Skill, arm, perception};

/// How far below the top surface the fingers close on an object (metres).
const GRASP_DEPTH: f64 = 0.015;
/// Lowest tool height for a grasp: just above the table plane.
const MIN_GRASP_Z: f64 = 0.005;
/// Height above the support surface at which `put` opens the gripper.
const RELEASE_HEIGHT: f64 = 0.03;
/// How far a drawer is pulled or pushed (metres, along the robot's x axis). The drawer stops
/// at the end of its travel; the pull must stay inside the workspace (x >= 0.05 on
/// ur3-tabletop), which 15 cm from a handle at x = 0.19 did not.
const DRAWER_TRAVEL: f64 = 0.10;
/// How deep a button is pressed below its top (metres).
const PRESS_DEPTH: f64 = 0.005;
/// Spacing of the wiping passes (metres).
const WIPE_PASS: f64 = 0.015;

/// Run `body`; on failure, leave the arm safe and report the failure as feedback.
fn guarded(body: impl FnOnce() -> Result<Outcome, Failure>) -> Outcome {
    match body() {
        Ok(outcome) => outcome,
        Err(Failure(feedback)) => {
            recover();
            Outcome::failed(feedback)
        }
    }
}

/// Success, carrying the evaluator's remark when it made one.
fn done(remark: Option<String>) -> Outcome {
    match remark {
        Some(text) => Outcome::success().with_feedback(text),
        None => Outcome::success(),
    }
}

lightplanner_sdk::skill_args! {
    /// Arguments of `2dDetection`.
    pub struct DetectArgs {
        /// What to look for, e.g. "block", "red block", "bowl", "drawer".
        object: ObjectName,
    }
}

/// `2dDetection`: open-vocabulary detection returning every matching box.
pub struct Detect2d;

impl Skill for Detect2d {
    const NAME: &'static str = "2dDetection";
    const DESCRIPTION: &'static str = "Detect every visible object matching a name in the camera image. \
        Returns a list of detections, each with its label and bounding box [x0, y0, x1, y1] in pixels \
        (x grows to the right, y grows downwards).";
    type Args = DetectArgs;

    fn run(args: DetectArgs) -> Outcome {
        match perception::detect(&args.object.0) {
            Ok(found) if found.is_empty() => Outcome::failed("Detection result is empty."),
            Ok(found) => Outcome::success_with(perception::detections_json(&found)),
            Err(err) => Outcome::failed(crate::motion::describe(&err)),
        }
    }
}

lightplanner_sdk::skill_args! {
    /// Arguments of `pick`.
    pub struct PickArgs {
        /// The object to pick up, e.g. "red block".
        object: ObjectName,
        /// The bounding box of that object, from the latest detection.
        #[serde(rename = "box")]
                bbox: PixelBox,
    }
}

/// `pick`: grasp at the 3-D point under the box centre, lift, return home.
pub struct Pick;

impl Skill for Pick {
    const NAME: &'static str = "pick";
    const DESCRIPTION: &'static str = "Pick up an object with the gripper. `box` must be the bounding box \
        of that object as returned by 2dDetection; the gripper grasps whatever is at the centre of the box.";
    type Args = PickArgs;

    fn run(args: PickArgs) -> Outcome {
        guarded(|| {
            if arm::gripper()?.holding {
                return Err(Failure(
                    "The gripper is already holding an object; put it down before picking another.".into(),
                ));
            }
            let p = point_at_centre(&args.bbox)?;
            arm::open_gripper()?;
            approach(&p, (p.z - GRASP_DEPTH).max(MIN_GRASP_Z))?;
            let grip = arm::close_gripper()?;
            retreat(&p)?;
            if !grip.holding {
                arm::open_gripper()?;
                return Err(Failure(with_evaluation(
                    "Grasp failed: the gripper closed on nothing at the centre of the box.",
                    &format!("pick {}", args.object),
                )));
            }
            Ok(done(check_with_evaluator(&format!("pick {}", args.object))?))
        })
    }
}

lightplanner_sdk::skill_args! {
    /// Arguments of `put`.
    pub struct PutArgs {
        /// The object being held, e.g. "red block".
        object1: ObjectName,
        /// Where to put it, e.g. "blue block", "bowl", "drawer".
        object2: ObjectName,
        /// The bounding box of object2, from the latest detection.
        #[serde(rename = "box")]
        #[schemars(extend("x-lightplanner-label" = "object2"))]
                bbox: PixelBox,
    }
}

/// How far apart the samples of a destination's surface are, in box fractions (a 9 x 9 grid).
const SURFACE_SAMPLES: usize = 9;
/// Heights within this of each other are one surface (metres).
const LEVEL_TOLERANCE: f64 = 0.004;
/// Free surface needed around a release point (metres): a block's half diagonal and a margin.
const RELEASE_CLEARANCE: f64 = 0.035;

/// Where to release over the destination in `bbox`: above its centre, unless the centre is
/// taken by something standing on the destination's surface (a block on a plate), when the
/// nearest free spot of that surface is used, so the object goes beside it and not on top.
/// A destination whose centre is its top (a block to stack on) keeps its centre.
fn release_point(bbox: &PixelBox) -> Result<lightplanner_sdk::Vec3, Failure> {
    let centre = point_at_centre(bbox)?;
    let mut samples = Vec::with_capacity(SURFACE_SAMPLES * SURFACE_SAMPLES);
    for i in 0..SURFACE_SAMPLES {
        for j in 0..SURFACE_SAMPLES {
            let f = |k: usize| 0.1 + 0.8 * k as f64 / (SURFACE_SAMPLES - 1) as f64;
            let [x0, y0, x1, y1] = bbox.0;
            let u = x0 + (x1 - x0) * f(i);
            let v = y0 + (y1 - y0) * f(j);
            if let Ok(p) = perception::pixel_to_point(u, v) {
                samples.push(p);
            }
        }
    }
    // The destination's surface: the height most samples share.
    let level = samples
        .iter()
        .map(|p| p.z)
        .max_by_key(|z| samples.iter().filter(|q| (q.z - z).abs() <= LEVEL_TOLERANCE).count())
        .unwrap_or(centre.z);
    if centre.z <= level + 2.0 * LEVEL_TOLERANCE {
        return Ok(centre);
    }
    let on_level = |p: &lightplanner_sdk::Vec3| (p.z - level).abs() <= LEVEL_TOLERANCE;
    let free = samples
        .iter()
        .filter(|p| on_level(p))
        .filter(|p| samples.iter().all(|q| (q.x - p.x).hypot(q.y - p.y) > RELEASE_CLEARANCE || on_level(q)));
    let nearest = free.min_by(|a, b| {
        let d = |p: &&lightplanner_sdk::Vec3| (p.x - centre.x).hypot(p.y - centre.y);
        d(a).total_cmp(&d(b))
    });
    Ok(nearest.map_or(centre, |p| lightplanner_sdk::Vec3 { x: p.x, y: p.y, z: level }))
}

/// `put`: release the held object just above the destination's surface (beside what already
/// stands on it: [`release_point`]).
pub struct Put;

impl Skill for Put {
    const NAME: &'static str = "put";
    const DESCRIPTION: &'static str = "Put the object held in the gripper (object1) on or into object2. \
        `box` must be the bounding box of object2 as returned by 2dDetection.";
    type Args = PutArgs;

    fn run(args: PutArgs) -> Outcome {
        guarded(|| {
            if !arm::gripper()?.holding {
                return Err(Failure("The gripper is not holding anything; pick the object first.".into()));
            }
            let p = release_point(&args.bbox)?;
            approach(&p, p.z + RELEASE_HEIGHT)?;
            arm::open_gripper()?;
            retreat(&p)?;
            Ok(done(check_with_evaluator(&format!("put {} {}", args.object1, args.object2))?))
        })
    }
}

lightplanner_sdk::skill_args! {
    /// Arguments of `open` and `close`.
    pub struct DrawerArgs {
        /// The drawer to operate, e.g. "drawer".
        object: ObjectName,
        /// The bounding box of the drawer (its handle), from the latest detection.
        #[serde(rename = "box")]
                bbox: PixelBox,
    }
}

/// Grip the handle under the box centre, slide it by `dx` along x, release, go home.
fn slide_drawer(args: &DrawerArgs, dx: f64, verb: &str) -> Outcome {
    guarded(|| {
        if arm::gripper()?.holding {
            return Err(Failure(format!(
                "The gripper is holding an object; put it down before you {verb} the drawer."
            )));
        }
        let p = point_at_centre(&args.bbox)?;
        let grip_z = (p.z - 0.01).max(MIN_GRASP_Z);
        arm::open_gripper()?;
        approach(&p, grip_z)?;
        if !arm::close_gripper()?.holding {
            arm::open_gripper()?;
            return Err(Failure(with_evaluation(
                &format!("Could not {verb} the drawer: the gripper found no handle at the centre of the box."),
                &format!("{verb} {}", args.object),
            )));
        }
        move_to(p.x + dx, p.y, grip_z)?;
        arm::open_gripper()?;
        // The drawer stops at the end of its travel and the tool with it: retreat straight up
        // from where the tool is, not from the commanded end point (a diagonal into the cabinet).
        let now = arm::current_pose()?;
        let end = lightplanner_sdk::Vec3 { x: now.x, y: now.y, z: p.z };
        retreat(&end)?;
        Ok(done(check_with_evaluator(&format!("{verb} {}", args.object))?))
    })
}

/// `open`: pull a drawer open by its handle.
pub struct Open;

impl Skill for Open {
    const NAME: &'static str = "open";
    const DESCRIPTION: &'static str = "Open a drawer by pulling its handle. `box` must be the bounding box \
        of the drawer as returned by 2dDetection.";
    type Args = DrawerArgs;

    fn run(args: DrawerArgs) -> Outcome {
        slide_drawer(&args, -DRAWER_TRAVEL, "open")
    }
}

/// `close`: push a drawer shut by its handle.
pub struct Close;

impl Skill for Close {
    const NAME: &'static str = "close";
    const DESCRIPTION: &'static str = "Close an open drawer by pushing its handle. `box` must be the bounding \
        box of the drawer as returned by 2dDetection.";
    type Args = DrawerArgs;

    fn run(args: DrawerArgs) -> Outcome {
        slide_drawer(&args, DRAWER_TRAVEL, "close")
    }
}

lightplanner_sdk::skill_args! {
    /// Arguments of `pushButton`.
    pub struct ButtonArgs {
        /// The button to press, e.g. "red button".
        object: ObjectName,
        /// The bounding box of the button, from the latest detection.
        #[serde(rename = "box")]
                bbox: PixelBox,
    }
}

/// `pushButton`: press down on the button with the closed gripper.
pub struct PushButton;

impl Skill for PushButton {
    const NAME: &'static str = "pushButton";
    const DESCRIPTION: &'static str = "Press a button with the closed gripper. `box` must be the bounding box \
        of the button as returned by 2dDetection.";
    type Args = ButtonArgs;

    fn run(args: ButtonArgs) -> Outcome {
        guarded(|| {
            if arm::gripper()?.holding {
                return Err(Failure("The gripper is holding an object; put it down before pressing a button.".into()));
            }
            let p = point_at_centre(&args.bbox)?;
            arm::close_gripper()?;
            approach(&p, (p.z - PRESS_DEPTH).max(0.0))?;
            retreat(&p)?;
            Ok(done(check_with_evaluator(&format!("pushButton {}", args.object))?))
        })
    }
}

lightplanner_sdk::skill_args! {
    /// Arguments of `wipe`.
    pub struct WipeArgs {
        /// The stain or dirty area to clean, e.g. "stain".
        object: ObjectName,
        /// The bounding box of the stain, from the latest detection.
        #[serde(rename = "box")]
                bbox: PixelBox,
    }
}

/// `wipe`: sweep the closed gripper over the area under the box in parallel passes.
pub struct Wipe;

impl Skill for Wipe {
    const NAME: &'static str = "wipe";
    const DESCRIPTION: &'static str = "Wipe a stain or dirty area clean by sweeping over it. `box` must be the \
        bounding box of the stain as returned by 2dDetection.";
    type Args = WipeArgs;

    fn run(args: WipeArgs) -> Outcome {
        guarded(|| {
            if arm::gripper()?.holding {
                return Err(Failure("The gripper is holding an object; put it down before wiping.".into()));
            }
            let centre = point_at_centre(&args.bbox)?;
            let mut corners = Vec::with_capacity(4);
            for (u, v) in args.bbox.corners() {
                corners.push(perception::pixel_to_point(u, v)?);
            }
            let (x_lo, x_hi) = span(corners.iter().map(|p| p.x));
            let (y_lo, y_hi) = span(corners.iter().map(|p| p.y));
            let z = centre.z.max(0.0);
            arm::close_gripper()?;
            move_to(x_lo, y_lo, z + crate::motion::APPROACH)?;
            move_to(x_lo, y_lo, z)?;
            let passes = (((x_hi - x_lo) / WIPE_PASS).ceil() as usize).clamp(1, 40);
            for i in 0..=passes {
                let x = x_lo + (x_hi - x_lo) * i as f64 / passes as f64;
                let (from, to) = if i % 2 == 0 { (y_lo, y_hi) } else { (y_hi, y_lo) };
                move_to(x, from, z)?;
                move_to(x, to, z)?;
            }
            retreat(&centre)?;
            Ok(done(check_with_evaluator(&format!("wipe {}", args.object))?))
        })
    }
}

/// The smallest and largest of a few coordinates.
fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
}

lightplanner_sdk::skill_args! {
    /// Arguments of `taskFinish`: none.
    pub struct FinishArgs {}
}

/// `taskFinish`: the planner's signal that the task is complete.
pub struct TaskFinish;

impl Skill for TaskFinish {
    const NAME: &'static str = "taskFinish";
    const DESCRIPTION: &'static str = "Call this once the task goal has been achieved, to end the task.";
    type Args = FinishArgs;

    fn run(_: FinishArgs) -> Outcome {
        Outcome::success().with_feedback("Task finished.")
    }
}
