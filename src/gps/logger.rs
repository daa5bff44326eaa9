//! A run's logs in `runs/<name>/`: TensorBoard's event file and `metrics.jsonl`, one
//! JSON object per logged step. Both are written from the run's committed state (each
//! step's numbers are in `state.json` before they are logged), so when a resumed run
//! opens its logs they are rewritten from the state and hold every committed step
//! exactly once, whatever instant the previous process was killed at.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::tensorboard::EventWriter;

/// The numbers logged at one step (TensorBoard's scalars and one line of
/// `metrics.jsonl`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Metrics {
    pub step: usize,
    pub values: BTreeMap<String, f64>,
}

impl Metrics {
    pub fn new(step: usize, values: &[(&str, f64)]) -> Self {
        Self {
            step,
            values: values.iter().map(|(k, v)| ((*k).to_string(), *v)).collect(),
        }
    }
}

/// TensorBoard event file plus a plain JSON-lines record of the same numbers.
pub struct Logger {
    tb: EventWriter,
    jsonl: PathBuf,
}

impl Logger {
    /// The log files in `dir` (`metrics.jsonl`, TensorBoard event files).
    pub fn existing_logs(dir: &Path) -> Result<Vec<PathBuf>> {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return Ok(Vec::new());
        };
        let mut out = Vec::new();
        for entry in entries {
            let path = entry?.path();
            let name = path.file_name().unwrap_or_default().to_string_lossy();
            if name == "metrics.jsonl" || name.starts_with("events.out.tfevents") {
                out.push(path);
            }
        }
        out.sort();
        Ok(out)
    }

    /// Opens the logs of a run whose committed state holds `records`: `metrics.jsonl`
    /// is rewritten from them atomically, a new event file gets all of them, and the
    /// event files of earlier processes are removed once it is written.
    pub fn open(dir: &Path, records: &[Metrics]) -> Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the log directory {}", dir.display()))?;
        let old_events: Vec<PathBuf> = Self::existing_logs(dir)?
            .into_iter()
            .filter(|p| !p.ends_with("metrics.jsonl"))
            .collect();
        let jsonl = dir.join("metrics.jsonl");
        let mut text = String::new();
        for r in records {
            text += &json_line(r);
        }
        crate::io::write_atomic(&jsonl, text.as_bytes())?;
        let mut logger = Self {
            tb: EventWriter::create(dir)?,
            jsonl,
        };
        for r in records {
            logger.add_scalars(r)?;
        }
        logger.tb.flush()?;
        for old in old_events {
            std::fs::remove_file(&old)
                .with_context(|| format!("cannot remove the old event file {}", old.display()))?;
        }
        Ok(logger)
    }

    fn add_scalars(&mut self, record: &Metrics) -> Result<()> {
        for (tag, v) in &record.values {
            self.tb.scalar(tag, record.step, *v as f32)?;
        }
        Ok(())
    }

    /// Adds a picture (RGB pixels, row-major) at `step` to the event file.
    pub fn image(&mut self, tag: &str, step: usize, picture: &crate::render::Rgb) -> Result<()> {
        self.tb
            .image(tag, step, &picture.pixels, picture.width, picture.height)?;
        self.tb.flush()
    }

    /// Logs one more committed step.
    pub fn append(&mut self, record: &Metrics) -> Result<()> {
        self.add_scalars(record)?;
        self.tb.flush()?;
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.jsonl)
            .with_context(|| format!("cannot write {}", self.jsonl.display()))?;
        f.write_all(json_line(record).as_bytes())
            .with_context(|| format!("cannot write {}", self.jsonl.display()))?;
        crate::io::kill_point("metrics.jsonl appended");
        Ok(())
    }
}

fn json_line(record: &Metrics) -> String {
    let mut object = serde_json::Map::new();
    object.insert("step".into(), record.step.into());
    for (tag, v) in &record.values {
        object.insert(tag.clone(), serde_json::json!(v));
    }
    format!("{}\n", serde_json::Value::Object(object))
}
