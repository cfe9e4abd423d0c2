//! The goal checker on hand-made states: each predicate once true, once false, with a reason.

use lightplanner::capability::sim::load_scene;
use lightplanner::catalog::scene as scene_location;
use lightplanner::goal::{Predicate, check, evaluate};
use lightplanner_sim::{SceneState, World};

fn state(scene: &str) -> SceneState {
    let scene = load_scene(&scene_location(scene).unwrap()).unwrap();
    World::new(&scene, 0).unwrap().state()
}

fn object<'a>(s: &'a mut SceneState, id: &str) -> &'a mut lightplanner_sim::ObjectState {
    s.objects.iter_mut().find(|o| o.id == id).unwrap()
}

fn pair(a: &str, b: &str) -> [String; 2] {
    [a.to_string(), b.to_string()]
}

/// Asserts `p` is false on `before` and true on `after`, and that the reasons say something.
fn flips(p: Predicate, before: &SceneState, after: &SceneState) {
    let no = check(&p, before);
    let yes = check(&p, after);
    assert!(!no.holds, "{p} should not hold: {}", no.reason);
    assert!(yes.holds, "{p} should hold: {}", yes.reason);
    assert!(!no.reason.is_empty() && no.reason != yes.reason, "{p}: '{}' vs '{}'", no.reason, yes.reason);
}

#[test]
fn on_above_and_in() {
    let before = state("blocks-basic");
    let mut after = before.clone();
    object(&mut after, "red_block").rests_on = Some("blue_block".into());
    object(&mut after, "green_block").rests_on = Some("red_block".into());
    object(&mut after, "yellow_block").rests_on = Some("box".into());
    object(&mut after, "yellow_block").inside = Some("box".into());
    flips(Predicate::On(pair("red_block", "blue_block")), &before, &after);
    flips(Predicate::Above(pair("green_block", "blue_block")), &before, &after);
    flips(Predicate::In(pair("yellow_block", "box")), &before, &after);
    assert!(check(&Predicate::On(pair("blue_block", "table")), &after).holds);
    assert!(!check(&Predicate::On(pair("yellow_block", "box")), &after).holds, "inside is not on");
    assert_eq!(check(&Predicate::On(pair("red_block", "blue_block")), &before).reason, "red_block rests on the table");
}

#[test]
fn holding_something_and_nothing() {
    let empty = state("blocks-basic");
    let mut holding = empty.clone();
    holding.held = Some("red_block".into());
    object(&mut holding, "red_block").held = true;
    flips(Predicate::Holding(Some("red_block".into())), &empty, &holding);
    flips(Predicate::Holding(None), &holding, &empty);
    let mut handle = empty.clone();
    handle.held_handle = Some("drawer".into());
    let c = check(&Predicate::Holding(None), &handle);
    assert!(!c.holds && c.reason.contains("handle"), "{}", c.reason);
    assert!(!check(&Predicate::On(pair("red_block", "table")), &holding).holds, "a held block is on nothing");
}

#[test]
fn drawer_button_stain_and_toppling() {
    let before = state("kitchen-drawer");
    let mut after = before.clone();
    let drawer = object(&mut after, "drawer").drawer.as_mut().unwrap();
    drawer.extension = drawer.travel;
    drawer.open = true;
    object(&mut after, "button").pressed = Some(true);
    object(&mut after, "stain").clean = Some(true);
    object(&mut after, "stain").wiped_fraction = Some(0.9);
    object(&mut after, "green_block").toppled = true;
    flips(Predicate::DrawerOpen("drawer".into()), &before, &after);
    flips(Predicate::DrawerClosed("drawer".into()), &after, &before);
    flips(Predicate::ButtonPressed("button".into()), &before, &after);
    flips(Predicate::ButtonReleased("button".into()), &after, &before);
    flips(Predicate::StainClean("stain".into()), &before, &after);
    flips(Predicate::NotToppled("green_block".into()), &after, &before);
    assert!(check(&Predicate::DrawerOpen("drawer".into()), &after).reason.contains("100%"));
}

#[test]
fn unknown_ids_and_wrong_kinds_are_false_with_a_reason() {
    let s = state("kitchen-drawer");
    for p in [
        Predicate::On(pair("ghost", "table")),
        Predicate::DrawerOpen("button".into()),
        Predicate::ButtonPressed("drawer".into()),
        Predicate::StainClean("green_block".into()),
    ] {
        let c = check(&p, &s);
        assert!(!c.holds && !c.reason.is_empty(), "{p}: {}", c.reason);
    }
}

#[test]
fn a_report_lists_what_failed() {
    let s = state("blocks-basic");
    let goal = vec![Predicate::Holding(None), Predicate::On(pair("red_block", "blue_block"))];
    let report = evaluate(&goal, &s);
    assert!(!report.achieved());
    let failed: Vec<String> = report.failed().map(|c| c.predicate.to_string()).collect();
    assert_eq!(failed, ["on(red_block, blue_block)"]);
}

#[test]
fn predicates_read_as_in_task_files() {
    let goal: Vec<Predicate> = serde_json::from_str(
        r#"[{"on": ["a", "b"]}, {"holding": null}, {"holding": "a"}, {"drawer_open": "d"}, {"not_toppled": "a"}]"#,
    )
    .unwrap();
    assert_eq!(goal[1], Predicate::Holding(None));
    assert_eq!(goal[2], Predicate::Holding(Some("a".into())));
    assert!(serde_json::from_str::<Predicate>(r#"{"under": ["a", "b"]}"#).is_err());
    assert!(serde_json::from_str::<Predicate>(r#"{"on": ["a"]}"#).is_err());
}

#[test]
fn a_stain_left_dirty_and_an_object_left_in_place() {
    let before = state("kitchen-drawer");
    let mut after = before.clone();
    object(&mut after, "stain").clean = Some(true);
    object(&mut after, "stain").wiped_fraction = Some(0.9);
    // Flips the other way: dirty before, clean after.
    flips(Predicate::StainDirty("stain".into()), &after, &before);

    let before = state("blocks-basic");
    let mut after = before.clone();
    let seq = after.events.len();
    after.events.push(lightplanner_sim::Event {
        seq,
        time_s: 1.0,
        kind: lightplanner_sim::EventKind::Picked { object: "red_block".into(), carried: vec!["green_block".into()] },
    });
    flips(Predicate::NotMoved("red_block".into()), &after, &before);
    for moved in ["red_block", "green_block"] {
        let verdict = check(&Predicate::NotMoved(moved.into()), &after);
        assert!(!verdict.holds && verdict.reason == format!("{moved} was picked up"), "{moved}: {}", verdict.reason);
    }
    assert!(check(&Predicate::NotMoved("blue_block".into()), &after).holds);
    let read: Vec<Predicate> =
        serde_json::from_str(r#"[{"stain_dirty": "stain"}, {"not_moved": "blue_block"}]"#).unwrap();
    assert_eq!(read, [Predicate::StainDirty("stain".into()), Predicate::NotMoved("blue_block".into())]);
}
