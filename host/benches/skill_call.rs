//! One validated skill call end to end: schema validation, a fresh instance of the
//! pre-instantiated component, the guest's `invoke`, one capability call (perception.detect
//! on the mock backend, served on its worker thread) and the host's verdict on the result.
//! Also: loading the robot with a warm compiled-code cache.
//!
//! Run: `cargo bench -p lightplanner --bench skill_call`. Prints criterion's report and then
//! the median of each benchmark on a line of its own.

use criterion::{Criterion, criterion_group};
use lightplanner::Robot;
use lightplanner::capability::mock::MockBackend;
use lightplanner::robot;
use serde_json::json;
use std::hint::black_box;

fn skill_call(c: &mut Criterion) {
    let location = robot::resolve_robot("ur3-tabletop").unwrap();
    let robot = Robot::load(&location, Box::new(MockBackend::new())).unwrap();
    let args = json!({"object": "red block"});
    c.bench_function("validated_skill_call", |b| {
        b.iter(|| {
            let outcome = robot.call("2dDetection", black_box(&args)).unwrap();
            assert!(outcome.is_success());
            outcome
        })
    });
    let none = json!({});
    c.bench_function("call_without_capability", |b| b.iter(|| robot.call("taskFinish", black_box(&none)).unwrap()));
    c.bench_function("backend_round_trip", |b| b.iter(|| robot.with_backend(|b| b.gripper()).unwrap()));
    let invalid = json!({"object": "red block", "box": [1, 2, 3]});
    c.bench_function("rejected_invalid_call", |b| b.iter(|| robot.call("pick", black_box(&invalid)).unwrap()));
    c.bench_function("load_robot_warm_cache", |b| {
        b.iter(|| Robot::load(&location, Box::new(MockBackend::new())).unwrap())
    });
}

criterion_group!(benches, skill_call);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    let dir = std::env::var_os("CARGO_TARGET_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target"))
        .join("criterion");
    for name in [
        "validated_skill_call",
        "call_without_capability",
        "backend_round_trip",
        "rejected_invalid_call",
        "load_robot_warm_cache",
    ] {
        let path = dir.join(name).join("new/estimates.json");
        let Ok(text) = std::fs::read_to_string(&path) else { continue };
        let Ok(estimates) = serde_json::from_str::<serde_json::Value>(&text) else { continue };
        if let Some(ns) = estimates["median"]["point_estimate"].as_f64() {
            println!("median {name}: {:.1} µs", ns / 1000.0);
        }
    }
}
