//! The five mobile skills. Each arguments struct is the skill's LLM signature: its doc
//! comments become the schema descriptions the planner shows the model.

use lightplanner_sdk::{
    CapabilityError, Detection, ObjectName, Outcome, PixelBox, Skill, Value, arm, base, faces, json, perception,
};

/// A sentence for the planner from a capability error.
fn describe(err: &CapabilityError) -> String {
    match err {
        CapabilityError::Denied(why) => format!("The robot refused: {why}"),
        CapabilityError::Refused(why) => format!("The base could not do it: {why}"),
        CapabilityError::Timeout(why) => format!("The robot did not answer in time: {why}"),
        CapabilityError::Unavailable(why) => format!("The robot is unavailable: {why}"),
    }
}

/// Detections a search trusts: a detector's false positives score lower than a real object in
/// plain view, and driving off on one sends the robot to the wrong room.
const MIN_SCORE: f64 = 0.7;
/// Looks at each site before driving on: one detection can miss an object that is there.
const LOOKS_PER_SITE: usize = 2;

/// Fold the arm to its home pose and drive to `site`.
fn drive_to(site: &str) -> Result<(), String> {
    arm::home().map_err(|e| describe(&e))?;
    base::navigate(site).map_err(|e| describe(&e))
}

/// Fold the arm home and hand the point under `bbox` to a base command (approach, follow).
fn drive_at<R>(
    bbox: &PixelBox,
    command: impl FnOnce(lightplanner_sdk::Vec3) -> Result<R, CapabilityError>,
) -> Result<R, String> {
    let p = point_at(bbox)?;
    arm::home().map_err(|e| describe(&e))?;
    command(p).map_err(|e| describe(&e))
}

/// The robot-frame point at the centre of `bbox`, from the depth map.
fn point_at(bbox: &PixelBox) -> Result<lightplanner_sdk::Vec3, String> {
    let (u, v) = bbox.centre();
    perception::pixel_to_point(u, v).map_err(|e| describe(&e))
}

lightplanner_sdk::skill_args! {
    /// Arguments of `navigation`.
    pub struct NavigationArgs {
        /// The site to drive to, e.g. "kitchen" (a site name the robot knows).
        site: ObjectName,
    }
}

/// `navigation`: drive the base to a named site.
pub struct Navigation;

impl Skill for Navigation {
    const NAME: &'static str = "navigation";
    const DESCRIPTION: &'static str = "Drive the mobile base to a named site (a table in a room) and dock \
        there facing its table. The arm folds to its home pose first. Boxes detected before are no longer valid.";
    type Args = NavigationArgs;

    fn run(args: NavigationArgs) -> Outcome {
        let site = args.site.0;
        match drive_to(&site) {
            Ok(()) => {
                let room = base::sites().into_iter().find(|s| s.name == site).map(|s| s.room).unwrap_or_default();
                Outcome::success().with_feedback(format!("Arrived at '{site}' in the {room}."))
            }
            Err(why) => Outcome::failed(why),
        }
    }
}

lightplanner_sdk::skill_args! {
    /// Arguments of `search`.
    pub struct SearchArgs {
        /// What to look for, e.g. "yellow block" or "person".
        object: ObjectName,
    }
}

/// `search`: look at this site, then drive from site to site until the object is seen.
pub struct Search;

impl Skill for Search {
    const NAME: &'static str = "search";
    const DESCRIPTION: &'static str = "Search every site for an object: detect it here first, then drive to \
        each other site in turn until it is seen with confidence. Returns the detections where it was found (label and \
        bounding box [x0, y0, x1, y1] in pixels, like 2dDetection); the base stays at that site.";
    type Args = SearchArgs;

    fn run(args: SearchArgs) -> Outcome {
        let query = args.object.0;
        let here = base::current_site();
        let mut order: Vec<String> = here.iter().cloned().collect();
        order.extend(base::sites().into_iter().map(|s| s.name).filter(|n| Some(n) != here.as_ref()));
        if order.is_empty() {
            return Outcome::failed("This robot knows no sites to search.");
        }
        let mut looked = Vec::new();
        for site in order {
            if Some(&site) != base::current_site().as_ref()
                && let Err(why) = drive_to(&site)
            {
                return Outcome::failed(format!("Searching for {query}: {why}"));
            }
            for _ in 0..LOOKS_PER_SITE {
                match perception::detect(&query) {
                    Ok(found) => {
                        let confident: Vec<Detection> = found.into_iter().filter(|d| d.score >= MIN_SCORE).collect();
                        if !confident.is_empty() {
                            return Outcome::success_with(perception::detections_json(&confident))
                                .with_feedback(format!("Found {query} at '{site}'."));
                        }
                    }
                    Err(err) => return Outcome::failed(describe(&err)),
                }
            }
            looked.push(site);
        }
        Outcome::failed(format!("No {query} at any site (searched {}).", looked.join(", ")))
    }
}

lightplanner_sdk::skill_args! {
    /// Arguments of `moveTo`.
    pub struct MoveToArgs {
        /// The object to drive up to, e.g. "red cup".
        object: ObjectName,
        /// The bounding box of that object, from the latest detection.
        #[serde(rename = "box")]
        bbox: PixelBox,
    }
}

/// `moveTo`: drive along the table until the object is in front of the arm.
pub struct MoveTo;

impl Skill for MoveTo {
    const NAME: &'static str = "moveTo";
    const DESCRIPTION: &'static str = "Drive the base along the table until an object is right in front of \
        the arm, within its reach. `box` must be that object's bounding box from the latest detection. \
        Detect again afterwards: the boxes change when the base moves.";
    type Args = MoveToArgs;

    fn run(args: MoveToArgs) -> Outcome {
        match drive_at(&args.bbox, base::approach) {
            Ok(()) => Outcome::success()
                .with_feedback(format!("The {} is now in front of the arm. Detect again before acting.", args.object)),
            Err(why) => Outcome::failed(why),
        }
    }
}

lightplanner_sdk::skill_args! {
    /// Arguments of `follow`.
    pub struct FollowArgs {
        /// Who to follow, e.g. "person".
        object: ObjectName,
        /// The bounding box of that person, from the latest detection or face recognition.
        #[serde(rename = "box")]
        bbox: PixelBox,
    }
}

/// `follow`: follow a person until they stop.
pub struct Follow;

impl Skill for Follow {
    const NAME: &'static str = "follow";
    const DESCRIPTION: &'static str = "Follow a person with the base until they stop, and dock at the site \
        where they stopped. `box` must be that person's bounding box from the latest detection or face \
        recognition. Returns the site reached.";
    type Args = FollowArgs;

    fn run(args: FollowArgs) -> Outcome {
        match drive_at(&args.bbox, base::follow) {
            Ok(site) => Outcome::success_with(json!({ "site": site }))
                .with_feedback(format!("Followed the {} to '{site}'. Detect again before acting.", args.object)),
            Err(why) => Outcome::failed(why),
        }
    }
}

lightplanner_sdk::skill_args! {
    /// Arguments of `faceRecognition`.
    pub struct FaceArgs {
        /// The face id of the person to find, e.g. "alice".
        id: ObjectName,
    }
}

/// `faceRecognition`: find the person with a face id among the people in view.
pub struct FaceRecognition;

impl Skill for FaceRecognition {
    const NAME: &'static str = "faceRecognition";
    const DESCRIPTION: &'static str = "Recognise faces in the camera image and return the person whose face \
        id matches `id`: a detection labelled \"person\" with its bounding box [x0, y0, x1, y1] in pixels, \
        usable by follow, moveTo and put.";
    type Args = FaceArgs;

    fn run(args: FaceArgs) -> Outcome {
        let wanted = args.id.0;
        let seen = match faces::recognize() {
            Ok(seen) => seen,
            Err(err) => return Outcome::failed(describe(&err)),
        };
        let matching: Vec<Value> = seen
            .iter()
            .filter(|f| f.id.eq_ignore_ascii_case(&wanted))
            .map(|f| {
                let b = &f.bbox;
                json!({
                    "label": "person",
                    "face": f.id,
                    "box": [b.x0.round() as i64, b.y0.round() as i64, b.x1.round() as i64, b.y1.round() as i64],
                    "score": (f.score * 100.0).round() / 100.0,
                })
            })
            .collect();
        if !matching.is_empty() {
            return Outcome::success_with(matching).with_feedback(format!("Recognised {wanted}."));
        }
        if seen.is_empty() {
            return Outcome::failed(format!("No face in view; {wanted} is not here."));
        }
        let ids: Vec<&str> = seen.iter().map(|f| f.id.as_str()).collect();
        Outcome::failed(format!("{wanted} is not here; faces in view: {}.", ids.join(", ")))
    }
}
