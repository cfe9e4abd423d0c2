//! The mobile skill pack: the paper's mobile-robot skills for an arm on a wheeled base —
//! `navigation(site)`, `search(object)`, `moveTo(object, box)`, `follow(object, box)` and
//! `faceRecognition(id)`.
//!
//! Like the tabletop pack, perception returns every box and the planner chooses the parameter;
//! a skill that takes a box turns it into a 3-D point through the depth map and hands that to
//! the `base` capability. The base only drives with the arm at home, so every driving skill
//! homes the arm first. After the base moves, earlier boxes are stale: feedback says so.

mod skills;

lightplanner_sdk::export_pack!(
    skills::Navigation,
    skills::Search,
    skills::MoveTo,
    skills::Follow,
    skills::FaceRecognition,
);
