//! Renders a scene's home camera view with all detections, and prints the initial state.
//!
//! `cargo run -p lightplanner-sim --example render_scene -- tasks/scenes/kitchen-drawer.json [seed] [out.png]`

use std::path::Path;

use lightplanner_sim::{Scene, World};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = args.next().ok_or("usage: render_scene SCENE.json [SEED] [OUT.png]")?;
    let seed: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(0);
    let out = args.next().unwrap_or_else(|| "scene.png".into());
    let scene = Scene::load(Path::new(&path))?;
    let mut world = World::new(&scene, seed)?;
    let mut detections = Vec::new();
    for object in &scene.objects {
        for d in world.detect(&object.name) {
            if !detections.contains(&d) {
                detections.push(d);
            }
        }
    }
    for d in &detections {
        println!("{:<20} score {:.3} box {:?}", d.label, d.score, d.bbox);
    }
    std::fs::write(&out, world.render_png(&detections))?;
    println!("{}", serde_json::to_string_pretty(&world.state())?);
    eprintln!("wrote {out}");
    Ok(())
}
