//! `lightplanner build` and `lightplanner new skill`: the terminal side of
//! [`lightplanner::pack_build`] and [`lightplanner::scaffold`].

use anyhow::Result;
use clap::{Args, Subcommand};
use lightplanner::conformance;
use lightplanner::pack::manifest::Lang;
use lightplanner::pack::{build as pack_build, scaffold};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Arguments of `lightplanner build`.
#[derive(Debug, Args)]
pub struct BuildArgs {
    /// Pack folders or pack.toml files. Default: every plugins/*/pack.toml with a [build]
    /// section under the current folder (the C, Python and JavaScript packs of a checkout).
    packs: Vec<PathBuf>,
    /// Print one JSON object per pack (pack, lang, component, bytes, seconds, or error).
    #[arg(long)]
    json: bool,
}

/// Arguments of `lightplanner conformance`.
#[derive(Debug, Args)]
pub struct ConformanceArgs {
    /// Pack folders or pack.toml files. Default: every plugins/*/pack.toml under the current
    /// folder.
    packs: Vec<PathBuf>,
    /// Print one JSON object per pack with every check.
    #[arg(long)]
    json: bool,
}

/// Arguments of `lightplanner pin`.
#[derive(Debug, Args)]
pub struct PinArgs {
    /// Pack folders or pack.toml files (default: every plugins/*/pack.toml).
    packs: Vec<PathBuf>,
    /// Pin the schema files only, not the component (for a component built from source on
    /// each machine, whose bytes vary with the toolchain).
    #[arg(long)]
    no_component: bool,
}

/// `lightplanner packs ...`: the packs of a running `serve`.
#[derive(Debug, Args)]
pub struct PacksArgs {
    #[command(subcommand)]
    command: PacksCommand,
    /// The server.
    #[arg(long, global = true, default_value = "http://127.0.0.1:8080")]
    server: String,
    /// Its bearer token.
    #[arg(long, global = true, env = "LIGHTPLANNER_TOKEN", hide_env_values = true)]
    token: Option<String>,
}

/// What to do with the served packs.
#[derive(Debug, Subcommand)]
pub enum PacksCommand {
    /// Every pack with the version in use, the versions kept and the reload log (JSON).
    List,
    /// Use a kept version: NAME@VERSION (a version, or a component sha256 prefix).
    Use {
        /// NAME@VERSION.
        choice: String,
    },
    /// Go back to the version in use before the last swap or `use`.
    Rollback {
        /// The pack.
        name: String,
    },
}

/// `lightplanner new ...`.
#[derive(Debug, Subcommand)]
pub enum NewCommand {
    /// Scaffold a skill pack: pack.toml (with its build line), the skill's schema, the code
    /// and a conformance.json, in the chosen language. The skill counts the visible objects
    /// matching a name (perception only): replace it with yours, keeping the schema file and
    /// the code's schema equal (`lightplanner check` says where they differ).
    ///
    /// Then: lightplanner build DIR && lightplanner check DIR
    Skill {
        /// The skill's name as the LLM calls it (letters and digits, e.g. `countObjects`);
        /// the pack is named after it in kebab-case (`count-objects`).
        name: String,
        /// The language: rust (the SDK), c (wit-bindgen C + wasi-libc), python
        /// (componentize-py) or js (jco).
        #[arg(long, value_enum)]
        lang: Lang,
        /// Where to write the pack. Default: plugins/<pack> when ./plugins exists, else ./<pack>.
        #[arg(long)]
        dir: Option<PathBuf>,
        /// The lightplanner SDK crate a Rust pack depends on. Default: the `sdk/` folder of
        /// the checkout the pack is written into.
        #[arg(long)]
        sdk: Option<PathBuf>,
    },
}

/// Build the named packs (or every buildable one); exit 1 when one fails.
pub fn build(args: BuildArgs) -> Result<ExitCode> {
    let manifests = if args.packs.is_empty() {
        let found = pack_build::buildable_packs(Path::new("."));
        if found.is_empty() {
            anyhow::bail!("no plugins/*/pack.toml with a [build] section under the current folder; name the packs");
        }
        found
    } else {
        lightplanner::catalog::named_or_plugin_manifests(&args.packs).map_err(anyhow::Error::msg)?
    };
    let mut failed = 0;
    for manifest in &manifests {
        if !args.json {
            eprintln!("building {} ...", manifest.display());
        }
        match pack_build::build(manifest) {
            Ok(built) => {
                if args.json {
                    println!("{}", serde_json::to_string(&built)?);
                } else {
                    println!(
                        "built {} ({}): {}, {:.1} KiB in {:.1} s",
                        built.pack,
                        built.lang,
                        built.component.display(),
                        built.bytes as f64 / 1024.0,
                        built.seconds
                    );
                }
            }
            Err(err) => {
                failed += 1;
                if args.json {
                    println!("{}", serde_json::json!({"manifest": manifest, "error": format!("{err:#}")}));
                } else {
                    eprintln!("error: {err:#}");
                }
            }
        }
    }
    Ok(if failed == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// Scaffold what was asked.
pub fn new(command: NewCommand) -> Result<ExitCode> {
    match command {
        NewCommand::Skill { name, lang, dir, sdk } => {
            let pack = scaffold::pack_name(&name)?;
            let dir = dir.unwrap_or_else(|| {
                if Path::new("plugins").is_dir() { Path::new("plugins").join(&pack) } else { PathBuf::from(&pack) }
            });
            let written = scaffold::skill(&scaffold::Request { name: &name, lang, dir: &dir, sdk: sdk.as_deref() })?;
            for file in &written {
                println!("wrote {}", file.display());
            }
            eprintln!("next: lightplanner build {0} && lightplanner check {0}", dir.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Run the suite on each pack; exit 1 when any check fails.
pub fn conformance(args: ConformanceArgs) -> Result<ExitCode> {
    let manifests = lightplanner::catalog::named_or_plugin_manifests(&args.packs).map_err(anyhow::Error::msg)?;
    let mut failed = 0;
    for manifest in &manifests {
        let checks = match conformance::run(manifest) {
            Ok(checks) => checks,
            Err(err) => vec![conformance::Check { name: "setup".into(), passed: false, detail: format!("{err:#}") }],
        };
        let bad = checks.iter().filter(|c| !c.passed).count();
        failed += bad;
        if args.json {
            println!("{}", serde_json::json!({"pack": manifest, "passed": bad == 0, "checks": checks}));
            continue;
        }
        println!("{}: {} checks, {} failed", manifest.display(), checks.len(), bad);
        for check in &checks {
            if !check.passed {
                println!("  FAIL {}: {}", check.name, check.detail);
            }
        }
    }
    Ok(if failed == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// Write the pins of each pack.
pub fn pin(args: PinArgs) -> Result<ExitCode> {
    let manifests = lightplanner::catalog::named_or_plugin_manifests(&args.packs).map_err(anyhow::Error::msg)?;
    for manifest in &manifests {
        let component =
            if args.no_component { lightplanner::pack::pin::Pin::Off } else { lightplanner::pack::pin::Pin::Now };
        lightplanner::pack::pin::pin(manifest, component).map_err(|p| anyhow::anyhow!("{p}"))?;
        println!("pinned {}", manifest.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// Talk to a running `serve` about its packs; exit 1 when it refuses.
pub fn packs(args: PacksArgs) -> Result<ExitCode> {
    let (path, body) = match &args.command {
        PacksCommand::List => ("/packs", None),
        PacksCommand::Use { choice } => {
            let (name, version) =
                choice.split_once('@').ok_or_else(|| anyhow::anyhow!("'{choice}': give NAME@VERSION"))?;
            ("/packs/use", Some(serde_json::json!({"name": name, "version": version})))
        }
        PacksCommand::Rollback { name } => ("/packs/rollback", Some(serde_json::json!({"name": name}))),
    };
    let url = format!("{}{path}", args.server.trim_end_matches('/'));
    let agent: ureq::Agent = ureq::Agent::config_builder().http_status_as_error(false).build().into();
    let auth = args.token.as_ref().map(|t| format!("Bearer {t}"));
    let result = match body {
        None => {
            let mut call = agent.get(&url);
            if let Some(a) = &auth {
                call = call.header("Authorization", a);
            }
            call.call()
        }
        Some(body) => {
            let mut call = agent.post(&url).header("Content-Type", "application/json");
            if let Some(a) = &auth {
                call = call.header("Authorization", a);
            }
            call.send(body.to_string())
        }
    };
    let mut response = result.map_err(|e| anyhow::anyhow!("{url}: {e} (is `lightplanner serve` running there?)"))?;
    let status = response.status().as_u16();
    let text = response.body_mut().read_to_string().unwrap_or_default();
    println!("{text}");
    Ok(if status < 300 { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
