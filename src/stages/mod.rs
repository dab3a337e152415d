//! Stages: streaming MCAP→MCAP transforms, each one shape. The input's summary is read once
//! (`mcap_io::summary`), its records stream through once (twice for `map`, which needs every
//! scan before it can crop any ground truth) and are copied unchanged, and the stage's new
//! channels go into an [`McapOutput::after_input`](crate::mcap_io::McapOutput::after_input),
//! numbered above the input's and renamed into place only when complete.

pub mod complete;
pub mod eval;
pub mod ingest;
pub mod map;

use std::path::Path;

use crate::error::{Error, Result};
use crate::mcap_io::summary::{messages_on, read_summary};
use crate::mcap_io::{InputEvent, McapOptions, McapOutput, for_each_event};

/// A stage's input: its path and its summary, read once when the stage starts.
pub struct StageInput<'a> {
    path: &'a Path,
    summary: Option<mcap::Summary>,
}

impl<'a> StageInput<'a> {
    /// Reads the summary section (no chunk); a file without one streams all the same.
    pub fn open(path: &'a Path) -> Result<Self> {
        Ok(Self {
            path,
            summary: read_summary(path)?,
        })
    }

    pub fn path(&self) -> &'a Path {
        self.path
    }

    /// Messages on `topic` according to the summary (0 without statistics), for progress.
    pub fn messages_on(&self, topic: &str) -> usize {
        messages_on(self.summary.as_ref(), topic) as usize
    }

    /// One streaming pass over every record, in file order.
    pub fn stream(&self, f: impl FnMut(InputEvent) -> Result<()>) -> Result<()> {
        for_each_event(self.path, f)
    }

    /// The stage's output at `path`: new channels numbered above this input's. Refuses an
    /// output that is the input, and an input that already has one of `new_topics` (a stage
    /// run on its own output would write a second channel of the same name).
    pub fn output(
        &self,
        path: &Path,
        options: &McapOptions,
        new_topics: &[&str],
    ) -> Result<McapOutput> {
        self.check_output(path, new_topics)?;
        McapOutput::after_input(self.summary.as_ref(), path, options)
    }

    /// The checks of [`Self::output`], for a stage that reads its input before it creates its
    /// output (`map`).
    pub fn check_output(&self, path: &Path, new_topics: &[&str]) -> Result<()> {
        crate::atomic::refuse_overwriting_inputs(path, [self.path])?;
        if let Some(summary) = &self.summary
            && let Some(channel) = summary
                .channels
                .values()
                .find(|c| new_topics.contains(&c.topic.as_str()))
        {
            return Err(Error::format(
                self.path,
                format!(
                    "already has a {} channel (is it this stage's output?); run the stage on its input",
                    channel.topic
                ),
            ));
        }
        Ok(())
    }
}
