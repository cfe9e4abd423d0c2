//! Perception: query matching, boxes, occlusion, depth, noise, determinism, rendering.

mod common;

use common::*;
use lightplanner_sim::protocols::{pick, put};
use lightplanner_sim::{CameraInfo, SimError};

fn labels(w: &mut lightplanner_sim::World, q: &str) -> Vec<String> {
    let mut l: Vec<String> = w.detect(q).into_iter().map(|d| d.label).collect();
    l.sort();
    l
}

#[test]
fn open_vocabulary_queries() {
    let mut w = world("blocks-basic", 0);
    assert_eq!(labels(&mut w, "block"), ["blue block", "green block", "red block", "yellow block"]);
    assert_eq!(labels(&mut w, "Blocks"), labels(&mut w, "block"));
    assert_eq!(labels(&mut w, "the blue block"), ["blue block"]);
    assert_eq!(labels(&mut w, "the box"), ["box"]);
    assert_eq!(labels(&mut w, "BOWL"), ["bowl"]);
    assert_eq!(labels(&mut w, "plate"), ["plate"]);
    assert!(w.detect("unicorn").is_empty());
    assert!(w.detect("purple block").is_empty());
    let mut k = world("kitchen-drawer", 0);
    assert_eq!(labels(&mut k, "drawer"), ["drawer", "drawer handle"]);
    assert_eq!(labels(&mut k, "drawer handle"), ["drawer handle"]);
    assert_eq!(labels(&mut k, "dirty area"), ["coffee stain"]);
    assert_eq!(labels(&mut k, "stain"), ["coffee stain"]);
    assert_eq!(labels(&mut k, "button"), ["red button"]);
}

#[test]
fn boxes_cover_the_projected_object_and_scores_are_in_range() {
    let mut w = world("blocks-basic", 0);
    let cam = w.camera();
    let s = w.state();
    for d in w.detect("block") {
        assert!((0.5..=1.0).contains(&d.score), "{d:?}");
        let o = s.object(&d.label).unwrap();
        let top = [o.position[0], o.position[1], o.position[2] + 0.03];
        let (u, v, _) = cam.project(top).unwrap();
        assert!(d.bbox[0] < u && u < d.bbox[2] && d.bbox[1] < v && v < d.bbox[3], "{d:?} vs ({u}, {v})");
        // The box centre deprojects onto the block's top face.
        let (cu, cv) = d.centre();
        let p = w.pixel_to_point(cu, cv).unwrap();
        let size = match o.shape {
            lightplanner_sim::Shape::Cuboid { sz, .. } => sz,
            _ => unreachable!(),
        };
        assert!((p[2] - size).abs() < 1e-6, "{} at {p:?}", d.label);
        assert!((p[0] - o.position[0]).hypot(p[1] - o.position[1]) < 0.015);
    }
}

#[test]
fn a_block_covered_from_above_is_not_visible() {
    let objects = [
        block("red_block", 0.05, 0.25, 0.05),
        r#"{"id":"blue_block","name":"blue block","category":"block","color":"blue","size":[0.05,0.05,0.05],"x":0.25,"y":0.05}"#.into(),
    ]
    .join(",");
    let mut w = custom(&objects);
    assert_eq!(labels(&mut w, "block"), ["blue block"]);
    // A small block on a big one leaves the big one visible, and its box centre hits the top one.
    let mut t = world("stacking-tower", 0);
    let purple = bbox(&mut t, "block", "purple block");
    let p = t.pixel_to_point((purple[0] + purple[2]) / 2.0, (purple[1] + purple[3]) / 2.0).unwrap();
    assert!((p[2] - 0.09).abs() < 1e-6, "the descent would meet the white block first: {p:?}");
}

#[test]
fn the_held_object_is_not_seen() {
    let mut w = world("blocks-basic", 0);
    let b = bbox(&mut w, "block", "red block");
    pick(&mut w, b).unwrap();
    assert!(w.detect("red block").is_empty());
    let bowl = bbox(&mut w, "bowl", "bowl");
    put(&mut w, bowl).unwrap();
    assert_eq!(w.detect("red block").len(), 1);
}

#[test]
fn depth_and_deprojection() {
    let w = world("blocks-basic", 0);
    let cam = w.camera();
    assert_eq!((cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy), (640, 480, 615.0, 615.0, 320.0, 240.0));
    // Straight down from the camera: table at 0.4 m (nothing there in blocks-basic).
    let (u, v, _) = cam.project([0.25, 0.05, 0.0]).unwrap();
    assert!((w.depth_at(u, v).unwrap() - 0.4).abs() < 1e-9);
    let p = w.pixel_to_point(u, v).unwrap();
    assert!((p[0] - 0.25).abs() < 1e-9 && (p[1] - 0.05).abs() < 1e-9 && p[2].abs() < 1e-9);
    // On the yellow block's top: 0.34 m.
    let (u, v, _) = cam.project([0.20, -0.03, 0.06]).unwrap();
    assert!((w.depth_at(u, v).unwrap() - 0.34).abs() < 1e-9);
    let map = w.depth_map();
    assert_eq!(map.len(), 640 * 480);
    let (iu, iv) = (u.round(), v.round());
    assert!((map[(iv as usize) * 640 + iu as usize] as f64 - w.depth_at(iu, iv).unwrap()).abs() < 1e-6);
    assert!(matches!(w.pixel_to_point(640.0, 10.0), Err(SimError::OutOfImage(_))));
    assert!(matches!(w.depth_at(-1.0, 10.0), Err(SimError::OutOfImage(_))));
    assert!(matches!(w.depth_at(f64::NAN, 10.0), Err(SimError::NotFinite(_))));
    let _ = CameraInfo::home();
}

#[test]
fn seed_zero_is_noise_free_and_exact() {
    let scene = scene("blocks-basic");
    let mut w = world("blocks-basic", 0);
    for _ in 0..50 {
        assert_eq!(w.detect("block"), w.detect_ground_truth("block"));
        assert_eq!(w.detect("block").len(), 4);
    }
    let s = w.state();
    for spec in &scene.objects {
        let o = s.object(&spec.id).unwrap();
        assert_eq!((o.position[0], o.position[1], o.yaw), (spec.x, spec.y, spec.yaw));
    }
}

fn run(seed: u64) -> (Vec<Vec<lightplanner_sim::Detection>>, String) {
    let mut w = world("blocks-basic", seed);
    let mut dets = Vec::new();
    for q in ["block", "bowl", "red block", "box"] {
        dets.push(w.detect(q));
    }
    if let Some(d) = w.detect("green block").first().cloned() {
        let _ = pick(&mut w, d.bbox);
        if let Some(b) = w.detect("bowl").first().cloned() {
            let _ = put(&mut w, b.bbox);
        }
    }
    (dets, serde_json::to_string(&w.state()).unwrap())
}

#[test]
fn same_seed_same_world_different_seed_differs() {
    assert_eq!(run(7), run(7));
    assert_eq!(run(0), run(0));
    assert_ne!(run(7).1, run(8).1);
    assert_ne!(run(7).0, run(8).0);
}

#[test]
fn placement_jitter_is_small_and_present() {
    let scene = scene("blocks-basic");
    let mut moved = 0;
    for seed in 1..=20 {
        let s = world("blocks-basic", seed).state();
        for spec in &scene.objects {
            let o = s.object(&spec.id).unwrap();
            let d = (o.position[0] - spec.x).hypot(o.position[1] - spec.y);
            assert!(d <= 0.012, "seed {seed}: {} moved {d}", spec.id);
            if d > 0.002 {
                moved += 1;
            }
        }
    }
    assert!(moved > 20 * scene.objects.len() / 2, "jitter happens: {moved}");
}

#[test]
fn perception_noise_rates_are_roughly_as_stated() {
    let mut w = world("blocks-basic", 11);
    let truth = w.detect_ground_truth("block");
    assert_eq!(truth.len(), 4);
    let calls = 600;
    let (mut missed, mut false_pos, mut max_jitter) = (0usize, 0usize, 0.0f64);
    for _ in 0..calls {
        let dets = w.detect("block");
        let mut real = 0;
        for d in &dets {
            match truth.iter().find(|t| t.label == d.label && (t.bbox[0] - d.bbox[0]).abs() <= 3.0) {
                Some(t) => {
                    real += 1;
                    for k in 0..4 {
                        max_jitter = max_jitter.max((t.bbox[k] - d.bbox[k]).abs());
                    }
                }
                None => false_pos += 1,
            }
        }
        missed += truth.len() - real;
    }
    let miss_rate = missed as f64 / (calls * truth.len()) as f64;
    let fp_rate = false_pos as f64 / calls as f64;
    assert!((0.07..=0.13).contains(&miss_rate), "miss rate {miss_rate}");
    assert!((0.025..=0.08).contains(&fp_rate), "false positive rate {fp_rate}");
    assert!(max_jitter > 0.0 && max_jitter <= 3.0, "jitter {max_jitter}");
}

#[test]
fn render_produces_a_valid_png() {
    let mut w = world("kitchen-drawer", 0);
    let mut dets = w.detect("block");
    dets.extend(w.detect("drawer"));
    let png_bytes = w.render_png(&dets);
    assert_eq!(&png_bytes[..8], b"\x89PNG\r\n\x1a\n");
    let decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (640, 480));
    assert_eq!(info.color_type, png::ColorType::Rgb);
    // Box outline pixels are drawn in the first box colour (pure green).
    let d = &dets[0];
    let (x, y) = (d.bbox[0] as usize, ((d.bbox[1] + d.bbox[3]) / 2.0) as usize);
    let i = 3 * (y * 640 + x);
    assert_eq!(&buf[i..i + 3], &[0, 230, 0]);
}
