//! The tabletop skill pack: the paper's perception and manipulation skills for a UR3-like arm
//! with an eye-in-hand RGB-D camera.
//!
//! Perception and action are separate skills: `2dDetection` returns every matching box and the
//! planner chooses the parameter; each action skill turns a box into a 3-D point through the
//! depth map (the paper's GetPickPos), moves linearly (MoveArmTo) and checks what happened.
//! Everything goes through host capabilities; expected failures are failed outcomes with
//! feedback, never traps.

mod motion;
mod skills;

lightplanner_sdk::export_pack!(
    skills::Detect2d,
    skills::Pick,
    skills::Put,
    skills::Open,
    skills::Close,
    skills::PushButton,
    skills::Wipe,
    skills::TaskFinish,
);
