//! `lightplanner bench packs`: what a skill pack costs per language — component size, the cold
//! load (compiling the component), the cached load (the compiled-code cache) and a warm call
//! (a fresh instance and one `invoke`, the way every skill call runs).

use super::stats::{median, percentile};
use anyhow::{Context, Result, bail};
use clap::Args;
use lightplanner::catalog::Location;
use lightplanner::conformance::Harness;
use lightplanner::pack::manifest::{Lang, PackManifest};
use lightplanner::runtime::Limits;
use lightplanner::{pack, runtime};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Arguments of `bench packs`.
#[derive(Debug, Args)]
pub struct PacksArgs {
    /// Pack folders or pack.toml files (default: every plugins/*/pack.toml under the current
    /// folder; C, Python and JavaScript ones must be built).
    packs: Vec<PathBuf>,
    /// Cold compiles per pack (the median is reported).
    #[arg(long, default_value_t = 3)]
    compiles: usize,
    /// Warm calls per pack (p50 and p90 reported).
    #[arg(long, default_value_t = 20)]
    calls: usize,
    /// Print one JSON object per pack.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, serde::Serialize)]
struct Figures {
    pack: String,
    lang: String,
    component_bytes: usize,
    cold_compile_ms: f64,
    cached_load_ms: f64,
    skill: String,
    warm_call_p50_ms: f64,
    warm_call_p90_ms: f64,
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

fn measure(manifest_path: &std::path::Path, args: &PacksArgs) -> Result<Figures> {
    let location = Location::Disk(manifest_path.to_path_buf());
    let manifest = PackManifest::load(&location)?;
    let (bytes, _) = pack::component_bytes(&location, &manifest).map_err(|p| anyhow::anyhow!("{p}"))?;
    let engine = runtime::engine();
    let mut cold = Vec::new();
    for _ in 0..args.compiles {
        let start = Instant::now();
        wasmtime::component::Component::new(engine, &bytes).map_err(|e| anyhow::anyhow!("{e:#}"))?;
        cold.push(ms(start));
    }
    runtime::compile_cached(&bytes).map_err(|e| anyhow::anyhow!("{e:#}"))?;
    let mut cached = Vec::new();
    for _ in 0..args.compiles.max(3) {
        let start = Instant::now();
        runtime::compile_cached(&bytes).map_err(|e| anyhow::anyhow!("{e:#}"))?;
        cached.push(ms(start));
    }
    let harness = Harness::new(manifest_path)?;
    let case = harness.sample_case().context("conformance.json has no successful case without setup to time")?;
    let (skill, call_args) = &case.call;
    let mut warm = Vec::new();
    for _ in 0..args.calls {
        // A fresh world each time, so every call does the same work.
        let robot = harness.robot(Limits::default().fuel)?;
        let start = Instant::now();
        let outcome = robot.call(skill, call_args)?;
        warm.push(ms(start));
        if !outcome.is_success() {
            bail!("{skill} failed while timing: {}", outcome.feedback.unwrap_or_default());
        }
    }
    let lang = match manifest.build.as_ref().map(|b| b.lang) {
        Some(lang) => lang.to_string(),
        None => Lang::Rust.to_string(),
    };
    Ok(Figures {
        pack: manifest.name,
        lang,
        component_bytes: bytes.len(),
        cold_compile_ms: median(&cold),
        cached_load_ms: median(&cached),
        skill: skill.clone(),
        warm_call_p50_ms: percentile(&warm, 0.5),
        warm_call_p90_ms: percentile(&warm, 0.9),
    })
}

/// Measure each pack and print the table (or JSON lines).
pub fn run(args: PacksArgs) -> Result<ExitCode> {
    if args.compiles == 0 || args.calls == 0 {
        bail!("--compiles and --calls must be at least 1");
    }
    let manifests = lightplanner::catalog::named_or_plugin_manifests(&args.packs).map_err(anyhow::Error::msg)?;
    if !args.json {
        println!(
            "{:<10} {:<7} {:>10} {:>13} {:>12} {:<12} {:>13} {:>13}",
            "pack", "lang", "size KiB", "cold load ms", "cached ms", "skill", "call p50 ms", "call p90 ms"
        );
    }
    for manifest in &manifests {
        let f = measure(manifest, &args).with_context(|| format!("{}", manifest.display()))?;
        if args.json {
            println!("{}", serde_json::to_string(&f)?);
        } else {
            println!(
                "{:<10} {:<7} {:>10.1} {:>13.0} {:>12.2} {:<12} {:>13.3} {:>13.3}",
                f.pack,
                f.lang,
                f.component_bytes as f64 / 1024.0,
                f.cold_compile_ms,
                f.cached_load_ms,
                f.skill,
                f.warm_call_p50_ms,
                f.warm_call_p90_ms
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
