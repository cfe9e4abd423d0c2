//! `replay:PATH`: the model outputs of a recorded trace, in order. A rerun with the same world
//! seed is then byte-identical to the recording — what CI uses for planner regression. A
//! recorded plan (`--plan on`) is replayed in its place.

use super::{Model, ModelError, Reply, Request};
use crate::trace::{self, Event};
use std::path::{Path, PathBuf};

/// Replies read from a trace.
pub struct ReplayModel {
    path: PathBuf,
    replies: Vec<(usize, Reply)>,
    next: usize,
}

impl ReplayModel {
    /// Read the model outputs of the trace at `path`.
    pub fn open(path: &Path) -> Result<Self, ModelError> {
        let events = trace::read(path).map_err(|e| ModelError::Failed(e.to_string()))?;
        let replies = events
            .into_iter()
            .filter_map(|e| match e {
                Event::ModelOutput { step, text, tokens, prefill_ms, decode_ms, .. } => {
                    Some((step, Reply { text, tokens, prefill_ms, decode_ms, constraint: None }))
                }
                // A plan is a model output too, in its place in the sequence.
                Event::Plan { step, text, prefill_ms, decode_ms, .. } => {
                    Some((step, Reply { text, tokens: None, prefill_ms, decode_ms, constraint: None }))
                }
                _ => None,
            })
            .collect();
        Ok(Self { path: path.to_path_buf(), replies, next: 0 })
    }
}

impl Model for ReplayModel {
    fn spec(&self) -> String {
        format!("replay:{}", self.path.display())
    }

    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        let Some((step, reply)) = self.replies.get(self.next).cloned() else {
            return Err(ModelError::GaveUp(format!(
                "the trace {} has no model output for step {}",
                self.path.display(),
                request.step
            )));
        };
        if step != request.step {
            return Err(ModelError::Failed(format!(
                "the trace {} recorded step {step} where the run is at step {}",
                self.path.display(),
                request.step
            )));
        }
        self.next += 1;
        on_token(&reply.text);
        Ok(reply)
    }
}
