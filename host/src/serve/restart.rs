//! A server started again over the trace directory of one that was killed takes up the task
//! that server was running: its journal (the newest trace, left without an `end`) is continued
//! as `run --resume` would (planner/resume.rs), as the first task of the new server. A task
//! that was stopped or emergency-stopped ended its trace and waits for the operator instead.

use super::{Shared, Submission};
use crate::planner::resume::Journal;
use crate::trace::Event;
use std::path::{Path, PathBuf};

impl Shared {
    /// Queue the killed server's unfinished task, if the trace directory holds one; what
    /// cannot be taken up is logged (naming the file and why) and left as it is.
    pub(super) fn resume_unfinished(&self) {
        let Some(dir) = &self.options.trace_dir else { return };
        let Some(path) = newest_trace(dir) else { return };
        let journal = match Journal::open(&path) {
            Ok(journal) => journal,
            // A finished or stopped run is not ours to continue; anything else is worth a word.
            Err(crate::planner::resume::ResumeError::Ended { .. }) => return,
            Err(e) => {
                tracing::warn!("not resuming {}: {e}", path.display());
                return;
            }
        };
        if matches!(journal.events.last(), Some(Event::End { .. })) {
            return;
        }
        let setup = match journal.setup() {
            Ok(setup) => setup,
            Err(e) => {
                tracing::warn!("not resuming {}: {e}", path.display());
                return;
            }
        };
        let model = self.models.contains(&setup.model).then(|| setup.model.clone());
        let submission = Submission {
            shown: setup.task.name().to_string(),
            task: setup.task,
            seed: setup.seed,
            model,
            approve: false,
        };
        match self.queue(submission, Some(Box::new(journal))) {
            Ok(id) => tracing::info!("resuming {} as task {id}", path.display()),
            Err(e) => tracing::warn!("not resuming {}: {e}", path.display()),
        }
    }
}

/// The most recently written task trace of the directory.
fn newest_trace(dir: &Path) -> Option<PathBuf> {
    let entries = std::fs::read_dir(dir).ok()?;
    entries
        .filter_map(Result::ok)
        .filter(|e| {
            let name = e.file_name();
            let name = name.to_string_lossy();
            name.starts_with("serve-") && name.contains("-task-") && name.ends_with(".jsonl")
        })
        .filter_map(|e| Some((e.metadata().ok()?.modified().ok()?, e.path())))
        .max()
        .map(|(_, path)| path)
}
