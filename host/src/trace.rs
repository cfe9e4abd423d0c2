//! Run traces: one JSONL file per run, one event per line, appended and flushed as each event
//! happens, so a run that dies leaves everything up to its last event (schema:
//! `schemas/trace.schema.json`). The model outputs in a trace are what `replay:PATH` feeds
//! back, and the actions are what `lightplanner replay` re-executes. Every line carries the
//! value of a hash chain over the lines before it ([`chain`]), so an edit is detected.

pub mod chain;

use crate::action::{ParseError, ParsedAction};
use crate::memory::MemoryMode;
use crate::outcome::{Outcome, Violation};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The trace format version written in the `start` event (2: every line chained).
pub const TRACE_VERSION: u32 = 2;

/// Milliseconds per phase of one step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PhaseTimes {
    /// Prompt processing (local models; 0 where the model does not say).
    pub prefill_ms: f64,
    /// Token generation (or the whole request for remote models).
    pub decode_ms: f64,
    /// Parsing the reply.
    pub parse_ms: f64,
    /// Schema validation.
    pub validate_ms: f64,
    /// The skill call (WASM + capabilities + backend).
    pub skill_ms: f64,
}

impl PhaseTimes {
    /// Sum per phase.
    pub fn add(&mut self, other: &PhaseTimes) {
        self.prefill_ms += other.prefill_ms;
        self.decode_ms += other.decode_ms;
        self.parse_ms += other.parse_ms;
        self.validate_ms += other.validate_ms;
        self.skill_ms += other.skill_ms;
    }
}

/// One line of a trace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// The run's setup: everything needed to rebuild its world.
    Start {
        /// Trace format version.
        version: u32,
        /// Task name (or `adhoc`).
        task: String,
        /// The instruction given to the model.
        instruction: String,
        /// Task file or built-in name, when the run came from one.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        task_ref: Option<String>,
        /// Scene name or path.
        scene: String,
        /// Robot profile name or path.
        robot: String,
        /// World seed.
        seed: u64,
        /// The model spec.
        model: String,
        /// Memory mode.
        memory: MemoryMode,
        /// Derived attributes in memory.
        derived: bool,
        /// Step limit.
        max_steps: usize,
    },
    /// What the model was given at a step.
    Prompt {
        /// 1-based step.
        step: usize,
        /// sha256 of the rendered prompt.
        sha256: String,
        /// Length of the rendered prompt in characters.
        chars: usize,
        /// The rendered prompt itself (with `--trace-prompts`).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        text: Option<String>,
        /// The memory part of the prompt (compact text, or the history turns for `full`).
        memory: String,
        /// Its length in characters.
        memory_chars: usize,
    },
    /// What the model replied.
    ModelOutput {
        /// 1-based step.
        step: usize,
        /// The raw reply.
        text: String,
        /// Tokens generated, when the model says.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        tokens: Option<usize>,
        /// Prefill milliseconds.
        prefill_ms: f64,
        /// Decode milliseconds.
        decode_ms: f64,
        /// How the step grammar shaped the reply (constrained local models).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        constraint: Option<ConstraintRecord>,
    },
    /// The plan the model wrote (`--plan on`), before the step it precedes.
    Plan {
        /// The step it comes before.
        step: usize,
        /// The raw reply.
        text: String,
        /// Subgoals parsed from it (0: no plan; the run goes on without one).
        subgoals: usize,
        /// Prefill milliseconds.
        prefill_ms: f64,
        /// Decode milliseconds.
        decode_ms: f64,
    },
    /// The parsed action and its validation.
    Action {
        /// 1-based step.
        step: usize,
        /// The action, if one parsed.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        action: Option<ParsedAction>,
        /// Why none parsed.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        parse_error: Option<ParseError>,
        /// Schema violations (empty when valid).
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        violations: Vec<Violation>,
        /// Whether it goes on to the skill.
        valid: bool,
        /// The pack serving the skill (none for an unknown skill or no action).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pack: Option<PackProvenance>,
    },
    /// What happened.
    Outcome {
        /// 1-based step.
        step: usize,
        /// The outcome (the skill's, or the planner's feedback when nothing ran).
        outcome: Outcome,
        /// Whether a skill ran (false: parse error, violation, declined by the operator).
        executed: bool,
        /// Milliseconds per phase.
        times: PhaseTimes,
    },
    /// A physical action about to run: written and synced to disk before its skill is called,
    /// so a host that dies during the motion leaves it in the journal. Its `outcome` (also
    /// synced) follows; an intent without one is what `run --resume` resolves first.
    Intent {
        /// 1-based step.
        step: usize,
        /// The skill.
        skill: String,
    },
    /// An action the emergency stop cut off while it ran: the arm held where it was. Resume
    /// treats it as an intent without an outcome.
    Interrupted {
        /// 1-based step.
        step: usize,
        /// The skill.
        skill: String,
        /// What stopped it.
        reason: String,
    },
    /// A run taken up again from its journal (`run --resume`): the steps before were rebuilt
    /// (in the simulator, by re-running their executed actions), none re-actuated.
    Resume {
        /// The last step the journal held an outcome for.
        after_step: usize,
        /// Executed actions re-run to rebuild the simulated world.
        rebuilt: usize,
        /// The step whose action had an intent and no outcome, resolved next.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pending: Option<usize>,
    },
    /// The run's end.
    End {
        /// The summary.
        summary: serde_json::Value,
    },
}

/// Which pack served a skill call: a trace records it so that a replay can tell when the
/// code or the tool description behind a step has changed since.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PackProvenance {
    /// Pack name.
    pub name: String,
    /// Pack version.
    pub version: String,
    /// sha256 of the component bytes.
    pub component_sha256: String,
}

impl PackProvenance {
    /// The provenance of the pack serving `skill` on `robot`.
    pub fn of(robot: &crate::robot::Robot, skill: &str) -> Option<Self> {
        robot.pack_of(skill).map(|p| PackProvenance {
            name: p.manifest.name.clone(),
            version: p.manifest.version.to_string(),
            component_sha256: p.component_sha256.clone(),
        })
    }
}

/// Appends events to a trace file, flushing each, each line sealed with its chain value.
pub struct TraceWriter {
    file: File,
    path: PathBuf,
    chain: chain::Chain,
    /// Bytes of whole events written: a failed write is cut back to this, so no torn line.
    written: u64,
}

/// A trace that could not be written or read, naming the file and line.
#[derive(Debug, thiserror::Error)]
#[error("{path}{}: {reason}", line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct TraceError {
    /// The trace file.
    pub path: String,
    /// 1-based line, when it is about one.
    pub line: Option<usize>,
    /// What went wrong.
    pub reason: String,
}

impl TraceWriter {
    /// Create (truncate) the trace file.
    pub fn create(path: &Path) -> Result<Self, TraceError> {
        let err =
            |e: std::io::Error| TraceError { path: path.display().to_string(), line: None, reason: e.to_string() };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(err)?;
        }
        let chain = chain::Chain::from_env();
        Ok(Self { file: File::create(path).map_err(err)?, path: path.to_path_buf(), chain, written: 0 })
    }

    /// Open an existing trace to go on writing it (`run --resume`): a line torn by a kill is
    /// cut off, and the chain continues from the last whole line. The trace must be chained
    /// and intact: a journal that was edited is not resumed.
    pub fn append(path: &Path) -> Result<(Self, CheckedTrace), TraceError> {
        let name = path.display().to_string();
        let err = |reason: String| TraceError { path: name.clone(), line: None, reason };
        let (checked, whole) = read_journal(path, chain::Chain::from_env())?;
        match checked.seal {
            Seal::Intact => {}
            Seal::Unchained => {
                return Err(err("it is unchained (trace format version 1): it cannot be resumed".into()));
            }
            Seal::Broken { line } => {
                return Err(TraceError {
                    path: name,
                    line: Some(line),
                    reason: format!("the hash chain breaks here (edited, or keyed with another {})", chain::KEY_VAR),
                });
            }
        }
        let file = std::fs::OpenOptions::new().write(true).open(path).map_err(|e| err(e.to_string()))?;
        file.set_len(whole).map_err(|e| err(format!("cannot cut its torn last line: {e}")))?;
        let mut file = file;
        std::io::Seek::seek(&mut file, std::io::SeekFrom::End(0)).map_err(|e| err(e.to_string()))?;
        let writer = Self { file, path: path.to_path_buf(), chain: checked.chain.clone(), written: whole };
        Ok((writer, checked))
    }

    /// Append one event and make it durable (`fsync`): the journal's intents and their
    /// outcomes, which must survive a power cut, not only a crash of the process.
    pub fn write_synced(&mut self, event: &Event) -> Result<(), TraceError> {
        self.write(event)?;
        self.file.sync_data().map_err(|e| TraceError {
            path: self.path.display().to_string(),
            line: None,
            reason: format!("cannot sync the journal to disk ({e})"),
        })
    }

    /// Append one event and flush it to the OS. When the write fails (a full disk), what
    /// went out of this event is cut off again, so the file stays a readable trace of every
    /// event before it (docs/reliability.md row 25).
    pub fn write(&mut self, event: &Event) -> Result<(), TraceError> {
        let text = serde_json::to_string(event).expect("events serialize");
        let value = self.chain.value_for(&text);
        let mut line = chain::seal(&text, &value);
        line.push('\n');
        match self.file.write_all(line.as_bytes()).and_then(|_| self.file.flush()) {
            Ok(()) => {
                self.written += line.len() as u64;
                self.chain.advance(value);
                Ok(())
            }
            Err(e) => {
                let kept = match self.file.set_len(self.written) {
                    Ok(()) => "it holds every event before this one".to_string(),
                    Err(cut) => format!("its last line may be torn (cutting it failed: {cut})"),
                };
                Err(TraceError {
                    path: self.path.display().to_string(),
                    line: None,
                    reason: format!("cannot write the trace ({e}); {kept}"),
                })
            }
        }
    }
}

/// Whether a trace's chain holds.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case", tag = "chain")]
pub enum Seal {
    /// Every line carries the value its predecessors and its own text give.
    Intact,
    /// No line carries a chain value (format version 1).
    Unchained,
    /// The first line whose value does not follow (edited, inserted, moved, or keyed with
    /// another secret); 1-based.
    Broken {
        /// The line.
        line: usize,
    },
}

/// A trace read with its chain checked.
#[derive(Debug, Clone)]
pub struct CheckedTrace {
    /// Every event, in order.
    pub events: Vec<Event>,
    /// Whether the chain holds.
    pub seal: Seal,
    /// The chain after the last line (where an appended line continues it).
    pub chain: chain::Chain,
}

/// Read every event of a trace (its chain is not checked: [`read_checked`] does).
pub fn read(path: &Path) -> Result<Vec<Event>, TraceError> {
    Ok(read_checked(path, chain::Chain::from_env())?.events)
}

/// Read every event of a trace and check its chain, starting from `chain`.
pub fn read_checked(path: &Path, chain: chain::Chain) -> Result<CheckedTrace, TraceError> {
    let name = path.display().to_string();
    let bytes = read_regular(path)?;
    check_text(&name, utf8(&name, &bytes)?, chain)
}

/// A journal as a killed run left it: every whole line checked, a last line the kill tore
/// (no newline at its end) left out; and the length in bytes of the whole lines.
pub fn read_journal(path: &Path, chain: chain::Chain) -> Result<(CheckedTrace, u64), TraceError> {
    let name = path.display().to_string();
    let bytes = read_regular(path)?;
    let whole = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    Ok((check_text(&name, utf8(&name, &bytes[..whole])?, chain)?, whole as u64))
}

fn utf8<'a>(name: &str, bytes: &'a [u8]) -> Result<&'a str, TraceError> {
    std::str::from_utf8(bytes).map_err(|e| TraceError {
        path: name.to_string(),
        line: None,
        reason: format!("not UTF-8 text: {e}"),
    })
}

fn read_regular(path: &Path) -> Result<Vec<u8>, TraceError> {
    let name = path.display().to_string();
    // A FIFO or a device would block or never end: a trace is a regular file.
    let regular =
        std::fs::metadata(path).map_err(|e| TraceError { path: name.clone(), line: None, reason: e.to_string() })?;
    if !regular.is_file() {
        return Err(TraceError { path: name, line: None, reason: "not a regular file".into() });
    }
    std::fs::read(path).map_err(|e| TraceError { path: name, line: None, reason: e.to_string() })
}

/// The events of a trace's text, its chain checked from `chain` on.
pub fn check_text(name: &str, text: &str, mut chain: chain::Chain) -> Result<CheckedTrace, TraceError> {
    let mut events = Vec::new();
    let (mut sealed, mut unsealed, mut broken) = (0usize, 0usize, None);
    for (i, line) in text.lines().enumerate() {
        let err = |reason: String| TraceError { path: name.to_string(), line: Some(i + 1), reason };
        if line.trim().is_empty() {
            continue;
        }
        let (text, value) = chain::unseal(line);
        match value {
            Some(value) => {
                sealed += 1;
                if broken.is_none() && chain.value_for(&text) != value {
                    broken = Some(i + 1);
                }
                chain.advance(value.to_string());
            }
            None => {
                unsealed += 1;
                if sealed > 0 && broken.is_none() {
                    broken = Some(i + 1);
                }
            }
        }
        events.push(serde_json::from_str(&text).map_err(|e| err(format!("not a trace event: {e}")))?);
    }
    let seal = match (broken, sealed, unsealed) {
        (Some(line), _, _) => Seal::Broken { line },
        (None, 0, _) => Seal::Unchained,
        // A chained trace whose first lines carry no value: they were put in front of it.
        (None, _, 0) => Seal::Intact,
        (None, _, _) => Seal::Broken { line: 1 },
    };
    if !matches!(events.first(), Some(Event::Start { .. })) {
        return Err(TraceError {
            path: name.to_string(),
            line: Some(1),
            reason: "a trace starts with a `start` event".into(),
        });
    }
    Ok(CheckedTrace { events, seal, chain })
}

/// What constrained decoding did in one reply, as a trace keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConstraintRecord {
    /// Tokens the grammar forced (fed without sampling).
    pub forced: usize,
    /// Tokens sampled under a mask.
    pub sampled: usize,
    /// Milliseconds spent computing masks.
    pub mask_ms: f64,
}

impl ConstraintRecord {
    /// The record of a reply's statistics.
    pub fn from_stats(stats: &crate::llm::constrain::ConstraintStats) -> Self {
        Self { forced: stats.forced, sampled: stats.sampled, mask_ms: stats.mask_us.iter().sum::<f64>() / 1e3 }
    }
}
