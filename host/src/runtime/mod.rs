//! The wasmtime side: one engine per process (fuel and epochs on), an epoch ticker thread as
//! the wall-clock backstop, and a compiled-code cache so a second load of a component is fast.

pub mod guest;
pub mod host;

pub use host::linker;

use crate::shared::{cache_dir, sha256_hex};
use std::hash::{Hash, Hasher};
use std::sync::OnceLock;
use std::time::Duration;
use wasmtime::component::Component;
use wasmtime::{Config, Engine};

/// The WIT package and the version range this host serves.
pub const WIT_PACKAGE: &str = "lightplanner:skill";
/// The WIT version this host implements.
pub const WIT_VERSION: semver::Version = semver::Version::new(0, 2, 0);
/// Every WIT `major.minor` this host serves: components built against any of them load
/// unchanged (0.1: perception, arm, evaluator, log; 0.2 adds base and faces).
pub const SERVED_VERSIONS: &[(u64, u64)] = &[(0, 1), (0, 2)];

/// How often the epoch advances; deadlines are whole ticks, so a timeout fires within one tick.
pub const EPOCH_TICK: Duration = Duration::from_millis(5);

wasmtime::component::bindgen!({
    path: "../wit/since_v0.2.0",
    world: "skill-pack",
});

/// The previous WIT version (`wit/since_v0.1.0/skill.wit`), served beside the current one so packs
/// built against it load unchanged: the same host code implements both ([`host`]).
pub mod v0_1 {
    wasmtime::component::bindgen!({
        path: "../wit/since_v0.1.0",
        world: "skill-pack",
    });
}

/// Sandbox limits of one skill call.
#[derive(Debug, Clone, Copy, serde::Deserialize, serde::Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// Fuel (roughly, WebAssembly instructions) one call may spend: deterministic.
    pub fuel: u64,
    /// Wall-clock deadline of one call, host calls included (milliseconds).
    pub timeout_ms: u64,
    /// Linear memory a call may grow to (MiB).
    pub memory_mib: u64,
    /// How long one capability call may take before the host gives up on the backend (ms).
    pub backend_timeout_ms: u64,
    /// Largest result or feedback a skill may return (bytes).
    pub max_output_bytes: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            fuel: 2_000_000_000,
            timeout_ms: 10_000,
            memory_mib: 64,
            backend_timeout_ms: 2_000,
            max_output_bytes: 1 << 20,
        }
    }
}

/// The process-wide engine, with its epoch ticker started.
pub fn engine() -> &'static Engine {
    static ENGINE: OnceLock<Engine> = OnceLock::new();
    ENGINE.get_or_init(|| {
        let mut config = Config::new();
        config.consume_fuel(true).epoch_interruption(true).wasm_component_model(true);
        // Every skill call is a fresh instance. The pooling allocator reuses pre-reserved
        // slots and, where the kernel has PAGEMAP_SCAN (Linux 6.7+), resets only the pages a
        // call dirtied, in place: no unmap, so no TLB shootdown across cores. Measured on 2
        // cores: a validated skill call 18-21 µs this way, 83-90 µs mapping on demand
        // (docs/skill-runtime.md). Without PAGEMAP_SCAN, or with LIGHTPLANNER_POOLING=0, or
        // where the address space cannot be reserved, instances are mapped on demand.
        let pooling_wanted = std::env::var("LIGHTPLANNER_POOLING").map_or(true, |v| v != "0");
        let pooled = pooling_wanted
            .then(|| {
                config.allocation_strategy(pooling());
                Engine::new(&config)
                    .inspect_err(|err| tracing::info!(%err, "pooling allocator unavailable; mapping on demand"))
                    .ok()
            })
            .flatten();
        let engine = pooled.unwrap_or_else(|| {
            config.allocation_strategy(wasmtime::InstanceAllocationStrategy::OnDemand);
            Engine::new(&config).expect("wasmtime engine configuration is valid")
        });
        let ticker = engine.weak();
        std::thread::Builder::new()
            .name("lightplanner-epoch".into())
            .spawn(move || {
                while let Some(engine) = ticker.upgrade() {
                    engine.increment_epoch();
                    drop(engine);
                    std::thread::sleep(EPOCH_TICK);
                }
            })
            .expect("spawn epoch ticker");
        engine
    })
}

/// Instance slots for concurrent skill calls: one per call in flight, across every robot of
/// the process (tests run many at once). Memories may grow to the profile schema's maximum
/// (4 GiB); the per-call cap is the store's limiter, so a bomb still reads `oom`.
fn pooling() -> wasmtime::InstanceAllocationStrategy {
    let mut pool = wasmtime::PoolingAllocationConfig::new();
    pool.total_component_instances(128)
        .total_core_instances(1024)
        .total_memories(128)
        .total_tables(512)
        .max_memory_size(4 << 30)
        // Reset only the pages a call dirtied, in place (Linux 6.7+ PAGEMAP_SCAN), instead of
        // unmapping them: an unmap flushes the TLB of every core the process runs on.
        .linear_memory_keep_resident(4 << 20)
        .table_keep_resident(64 << 10)
        .pagemap_scan(wasmtime::Enabled::Yes);
    wasmtime::InstanceAllocationStrategy::Pooling(pool)
}

/// Compile `wasm`, or load it from the compiled-code cache when this engine compiled it before.
/// A cache that cannot be read or written only costs a compile.
pub fn compile_cached(wasm: &[u8]) -> wasmtime::Result<Component> {
    let engine = engine();
    let mut hasher = std::collections::hash_map::DefaultHasher::new();
    engine.precompile_compatibility_hash().hash(&mut hasher);
    let key = format!("{}-{:016x}", &sha256_hex(wasm)[..32], hasher.finish());
    let path = cache_dir().join("components").join(format!("{key}.cwasm"));
    if path.exists() {
        // SAFETY: the file was written by `Component::serialize` of this same engine
        // configuration (the key includes the engine's compatibility hash) into our own cache.
        match unsafe { Component::deserialize_file(engine, &path) } {
            Ok(component) => return Ok(component),
            Err(err) => tracing::warn!(path = %path.display(), %err, "ignoring unreadable compiled component"),
        }
    }
    let component = Component::new(engine, wasm)?;
    if let Ok(bytes) = component.serialize() {
        let write = || -> std::io::Result<()> {
            std::fs::create_dir_all(path.parent().unwrap())?;
            let tmp = path.with_extension(format!("tmp{}", std::process::id()));
            std::fs::write(&tmp, bytes)?;
            std::fs::rename(tmp, &path)
        };
        if let Err(err) = write() {
            tracing::debug!(path = %path.display(), %err, "compiled-code cache not written");
        }
    }
    Ok(component)
}

/// The innermost message of a wasmtime error chain (the useful part).
pub fn root_message(err: &wasmtime::Error) -> String {
    format!("{err:#}")
}

/// Epoch ticks for a deadline of `ms` milliseconds (at least one).
pub fn ticks(ms: u64) -> u64 {
    (ms / EPOCH_TICK.as_millis() as u64).max(1)
}
