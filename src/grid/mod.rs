//! Many trainings at once: a grid of configs × numbers of training terrains × seeds
//! (the paper's Figure 2 is one), each cell a `train` run of its own, resumable, with
//! its result written atomically; and the report that aggregates the cells.
//!
//! A grid file (`experiments/grids/*.toml`):
//!
//! ```toml
//! name = "paper"                       # optional: the file's stem
//! record = "experiments/results/paper-grid" # optional: the committed record (below)
//! overrides = { "gps.iterations" = 10 } # optional: config keys set in every cell
//! [[cells]]
//! configs = ["deep50", "rnn20"]        # configs in experiments/ (or paths)
//! train_terrains = [1, 5, 10]          # the first k fixed training terrains
//! seeds = [0]
//! overrides = {}                       # optional: keys for this block's cells
//! label = "dropout"                    # optional: a variant's name, in its cells' ids
//! ```
//!
//! `baseline = "experiments/results/paper-grid"` (optional, at the top) names another
//! grid's record: the report then pairs each labelled cell with that record's cell of the
//! same config, terrains and seed ([`compare`]); with `baseline_label = "failure-aware"`
//! the record's cells of that label are the baselines, paired by their base config.
//!
//! A block with a `label` makes variants of its configs: cell `deep50-dropout-t10-s0`,
//! reported as the config `deep50-dropout`, with `label` and `base` (`deep50`) in its
//! result so a report can pair it with the unlabelled cell of the same network and seed.
//!
//! Each cell lives in `runs/grid/<grid>/<cell>/`: its config (`config.toml`), its run
//! (`models/`, `runs/`), its log (`train.log`) and, once it finished, `result.json`.
//! A cell whose `config.toml` no longer matches what the grid file and the configs make
//! of it is stale: it is neither resumed, nor skipped as finished, nor reported.
//!
//! The report writes the finished cells to the grid's record (`record`, the directory
//! committed to git): each cell's `result.json`, `config.toml` and best checkpoint under
//! `cells/<id>/`. A cell with no run directory of its own that the record holds is
//! finished, so a fresh clone's grid picks up where the committed one stopped; a
//! recorded cell is stale like any other when its `config.toml` differs from the grid's.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use serde::{Deserialize, Serialize};

use crate::gps::TrainConfig;

pub mod compare;
pub mod diagnosis;
pub mod interval;
pub mod report;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GridToml {
    name: Option<String>,
    record: Option<PathBuf>,
    baseline: Option<PathBuf>,
    baseline_label: Option<String>,
    #[serde(default)]
    overrides: toml::Table,
    cells: Vec<BlockToml>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BlockToml {
    configs: Vec<String>,
    train_terrains: Vec<usize>,
    seeds: Vec<u64>,
    #[serde(default)]
    overrides: toml::Table,
    label: Option<String>,
}

/// One training of the grid.
#[derive(Debug, Clone)]
pub struct Cell {
    /// `<config>-t<terrains>-s<seed>`: the cell's directory and run name.
    pub id: String,
    /// The config's name (its file stem), with the block's label if it has one
    /// (`deep50-dropout`).
    pub config_name: String,
    /// The block's label and the config it varies, for a labelled block.
    pub variant: Option<Variant>,
    pub train_terrains: usize,
    pub seed: u64,
    /// The cell's full config, as written to its `config.toml`.
    pub config_text: String,
    pub config: TrainConfig,
}

/// A grid file, every cell's config built and checked.
#[derive(Debug)]
pub struct Grid {
    pub name: String,
    /// `runs/grid/<name>`.
    pub root: PathBuf,
    /// The committed record of finished cells, if the grid has one.
    pub record: Option<PathBuf>,
    /// Another grid's record its labelled cells are compared with ([`compare`]).
    pub baseline: Option<PathBuf>,
    /// The baseline's cells of this label are its baselines (none: its unlabelled ones).
    pub baseline_label: Option<String>,
    pub cells: Vec<Cell>,
}

/// A labelled block's variant of a config (`[[cells]] label`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Variant {
    pub label: String,
    /// The config it varies (`deep50`).
    pub base: String,
}

/// A finished cell's record (`result.json`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CellResult {
    pub id: String,
    pub config: String,
    /// e.g. `deep50-softplus`.
    pub architecture: String,
    /// The initialization's recipe: `paper` or `dagger`.
    pub recipe: String,
    pub train_terrains: usize,
    pub seed: u64,
    pub train_success: f64,
    pub val_success: f64,
    pub test_success: f64,
    /// Mean forward speed of the successful test trials, m/s.
    pub test_speed: f64,
    pub best_iteration: usize,
    /// The estimated returns per training terrain of the initialization and of the
    /// result, on the final sample set.
    pub initial_estimate: f64,
    pub final_estimate: f64,
    /// Wall time of the training over all its sittings.
    pub seconds: f64,
    /// CPU time of the training over all its sittings (cells begun before it was
    /// recorded have none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_seconds: Option<f64>,
    /// Peak resident memory of the last sitting's process.
    pub peak_memory_bytes: u64,
    /// The threads it computed with.
    pub threads: usize,
    /// The supervised initialization θ⁰'s success, which GPS starts from (read from
    /// the run's state; cells finished before it was recorded get it from the report).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_success: Option<Success>,
    /// For a labelled block's cell: its label and base config.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variant: Option<Variant>,
    /// On-policy samples drawn in all (cells finished before it was recorded: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub on_policy_samples: Option<usize>,
}

pub use crate::evaluation::Success;

impl CellResult {
    /// The network and the unit type of the cell's architecture name
    /// (`deep50-softplus` → `deep50`, `softplus`), as the reports group and label them.
    pub fn network_and_units(&self) -> (String, String) {
        self.architecture
            .rsplit_once('-')
            .map(|(n, u)| (n.to_string(), u.to_string()))
            .unwrap_or_else(|| (self.architecture.clone(), String::new()))
    }
}

/// θ⁰'s success as the run logged it at step 0 (its state in `model_dir`), for a cell
/// whose result was written before `train` returned it; none if the run has no such
/// record.
pub fn initial_success(model_dir: &Path) -> Option<Success> {
    crate::gps::run_state::RunState::load(model_dir)
        .ok()?
        .initial_success()
}

/// Where a cell stands.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    New,
    /// Its run directory exists: it is resumed from its last committed state.
    Started,
    Done(Box<CellResult>),
    /// It ran (or began) with another config than the grid's now: these keys differ.
    Stale(Vec<String>),
    /// Its `config.toml` or `result.json` cannot be read: why. It is neither reported
    /// nor trained over, and the other cells go on.
    Corrupt(String),
}

/// Keys that say where a cell lives, not what it trains: moving a grid's directory
/// does not make its cells stale.
const LOCATION_KEYS: [&str; 3] = ["name", "models_dir", "runs_dir"];

impl Grid {
    /// Reads a grid file and builds every cell's config; an unknown config or key, a bad
    /// value, a duplicate cell or an unwritable output directory is an error here,
    /// before any training starts. `root` defaults to `runs/grid/<name>`, `record` to the
    /// grid file's.
    pub fn load(path: &Path, root: Option<PathBuf>, record: Option<PathBuf>) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read grid file {}", path.display()))?;
        let file: GridToml = toml::from_str(&text)
            .with_context(|| format!("grid file {} is not valid", path.display()))?;
        let name = match file.name {
            Some(n) => n,
            None => path
                .file_stem()
                .and_then(|s| s.to_str())
                .context("the grid file has no name")?
                .to_string(),
        };
        ensure!(
            !name.is_empty()
                && name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_".contains(c)),
            "grid name '{name}' must be letters, digits, '-' or '_'"
        );
        let root = root.unwrap_or_else(|| PathBuf::from("runs/grid").join(&name));
        let mut cells: Vec<Cell> = Vec::new();
        for (b, block) in file.cells.iter().enumerate() {
            ensure!(
                !block.configs.is_empty()
                    && !block.train_terrains.is_empty()
                    && !block.seeds.is_empty(),
                "cells block {} of {} has an empty list",
                b + 1,
                path.display()
            );
            for config in &block.configs {
                for &k in &block.train_terrains {
                    for &seed in &block.seeds {
                        let overrides = [&file.overrides, &block.overrides];
                        let label = block.label.as_deref();
                        let cell = Cell::build(config, k, seed, overrides, label, &root)
                            .with_context(|| {
                                format!("cells block {} of {}", b + 1, path.display())
                            })?;
                        if let Some(other) = cells.iter().find(|c| c.id == cell.id) {
                            bail!(
                                "duplicate cell {} in {} (config {}, {} terrains, seed {})",
                                other.id,
                                path.display(),
                                config,
                                k,
                                seed
                            );
                        }
                        cells.push(cell);
                    }
                }
            }
        }
        ensure!(!cells.is_empty(), "grid {} has no cells", path.display());
        let grid = Self {
            name,
            root,
            record: record.or(file.record),
            baseline: file.baseline,
            baseline_label: file.baseline_label,
            cells,
        };
        grid.check_writable()?;
        Ok(grid)
    }

    fn check_writable(&self) -> Result<()> {
        std::fs::create_dir_all(&self.root)
            .with_context(|| format!("cannot create the grid directory {}", self.root.display()))?;
        let probe = self.root.join(format!(".probe-{}", std::process::id()));
        std::fs::write(&probe, b"").with_context(|| {
            format!("the grid directory {} is not writable", self.root.display())
        })?;
        std::fs::remove_file(&probe).ok();
        Ok(())
    }

    pub fn cell_dir(&self, cell: &Cell) -> PathBuf {
        self.root.join(&cell.id)
    }

    /// Where a cell stands: its run directory decides, and where it has none, the record.
    pub fn status(&self, cell: &Cell) -> Result<Status> {
        if let Some(status) = self.finished_in(cell, &self.cell_dir(cell))? {
            return Ok(status);
        }
        if cell.model_dir().exists() {
            return Ok(Status::Started);
        }
        if let Some(recorded) = self.recorded_dir(cell) {
            if recorded.join("result.json").is_file() && !recorded.join("config.toml").is_file() {
                return Ok(Status::Stale(vec![format!(
                    "config (the record {} has no config.toml)",
                    recorded.display()
                )]));
            }
            if let Some(status) = self.finished_in(cell, &recorded)? {
                return Ok(status);
            }
        }
        Ok(Status::New)
    }

    /// The cell's place in the record, if the grid has one.
    pub fn recorded_dir(&self, cell: &Cell) -> Option<PathBuf> {
        self.record.as_ref().map(|r| r.join("cells").join(&cell.id))
    }

    /// Where a finished cell's `result.json` and `config.toml` are: its run directory, or
    /// the record when the run directory has none.
    pub fn result_dir(&self, cell: &Cell) -> PathBuf {
        let dir = self.cell_dir(cell);
        match self.recorded_dir(cell) {
            Some(recorded) if !dir.join("result.json").is_file() => recorded,
            _ => dir,
        }
    }

    /// Where a finished cell's `best.bpk` and `policy.json` are.
    pub fn checkpoint_dir(&self, cell: &Cell) -> PathBuf {
        let dir = self.result_dir(cell);
        if dir == self.cell_dir(cell) {
            cell.model_dir()
        } else {
            dir
        }
    }

    /// What `dir` (a run directory or a recorded cell) says: stale if its `config.toml`
    /// differs from the cell's, finished if it holds a result, else nothing.
    fn finished_in(&self, cell: &Cell, dir: &Path) -> Result<Option<Status>> {
        let stale = match stale_keys(cell, &dir.join("config.toml")) {
            Ok(stale) => stale,
            Err(e) => return Ok(Some(Status::Corrupt(format!("{e:#}")))),
        };
        if !stale.is_empty() {
            return Ok(Some(Status::Stale(stale)));
        }
        let result = dir.join("result.json");
        if !result.is_file() {
            return Ok(None);
        }
        let read = std::fs::read_to_string(&result)
            .with_context(|| format!("cannot read {}", result.display()))
            .and_then(|text| {
                serde_json::from_str::<CellResult>(&text)
                    .with_context(|| format!("{} is not a cell result", result.display()))
            });
        Ok(Some(match read {
            Ok(r) => Status::Done(Box::new(r)),
            Err(e) => Status::Corrupt(format!("{e:#}")),
        }))
    }

    /// The stale cells, each with the keys that differ: an error naming them, or none.
    pub fn refuse_stale(&self) -> Result<()> {
        let mut stale = Vec::new();
        for cell in &self.cells {
            if let Status::Stale(keys) = self.status(cell)? {
                stale.push(format!("{} ({})", cell.id, keys.join(", ")));
            }
        }
        let places = match &self.record {
            Some(r) => format!("{} and {}", self.root.display(), r.join("cells").display()),
            None => self.root.display().to_string(),
        };
        ensure!(
            stale.is_empty(),
            "{} cells of grid {} ran with another config than the grid's now: {}; move their directories out of {places} to train them again",
            stale.len(),
            self.name,
            stale.join("; "),
        );
        Ok(())
    }

    /// Trains one cell in this process (resuming it if it started), then writes its
    /// `result.json` atomically. A finished cell is left as it is. Another process
    /// running the same cell is an error (a lock file in the cell's directory).
    pub fn run_cell(&self, index: usize) -> Result<CellResult> {
        let cell = self.cells.get(index).with_context(|| {
            format!(
                "task index {index} is out of range: the grid has {} cells",
                self.cells.len()
            )
        })?;
        let dir = self.cell_dir(cell);
        std::fs::create_dir_all(&dir)?;
        let _lock = crate::io::RunLock::take(&dir.join("lock"), &format!("grid cell {}", cell.id))?;
        match self.status(cell)? {
            Status::Done(r) => {
                crate::say!("cell {} already finished", cell.id);
                return Ok(*r);
            }
            Status::Corrupt(why) => bail!(
                "cell {} is corrupt ({why}); move {} away to train it again",
                cell.id,
                self.result_dir(cell).display()
            ),
            Status::Stale(keys) => bail!(
                "cell {} ran with another config than the grid's now ({}); move {} away to train it again",
                cell.id,
                keys.join(", "),
                self.result_dir(cell).display()
            ),
            Status::New | Status::Started => {}
        }
        crate::io::write_atomic(&dir.join("config.toml"), cell.config_text.as_bytes())?;
        let resume = cell.model_dir().exists();
        crate::say!(
            "cell {} ({} of {}): {}",
            cell.id,
            index + 1,
            self.cells.len(),
            if resume { "resuming" } else { "starting" }
        );
        let summary = crate::training::train(
            cell.config.clone(),
            &crate::gps::TrainOptions {
                resume,
                cache_dir: None,
            },
        )
        .with_context(|| format!("training cell {}", cell.id))?;
        let result = CellResult {
            id: cell.id.clone(),
            config: cell.config_name.clone(),
            architecture: summary.architecture.clone(),
            recipe: summary.recipe.clone(),
            train_terrains: cell.train_terrains,
            seed: cell.seed,
            train_success: summary.train_success,
            val_success: summary.val_success,
            test_success: summary.test_success,
            test_speed: summary.reports.test.mean_speed,
            best_iteration: summary.best_iteration,
            initial_estimate: summary.initial_estimate,
            final_estimate: summary.final_estimate,
            seconds: summary.seconds,
            peak_memory_bytes: crate::usage::peak_memory_bytes(),
            cpu_seconds: summary.cpu_seconds,
            threads: rayon::current_num_threads(),
            initial_success: summary.initial_success,
            variant: cell.variant.clone(),
            on_policy_samples: Some(summary.on_policy_samples),
        };
        crate::io::write_atomic(
            &dir.join("result.json"),
            serde_json::to_string_pretty(&result)?.as_bytes(),
        )?;
        Ok(result)
    }
}

impl Cell {
    fn build(
        config: &str,
        train_terrains: usize,
        seed: u64,
        [grid_overrides, block_overrides]: [&toml::Table; 2],
        label: Option<&str>,
        root: &Path,
    ) -> Result<Self> {
        let path = TrainConfig::resolve(config)?;
        let base = path
            .file_stem()
            .and_then(|s| s.to_str())
            .context("a config file has no name")?
            .to_string();
        let variant = match label {
            None => None,
            Some(label) => {
                ensure!(
                    !label.is_empty()
                        && label
                            .chars()
                            .all(|c| c.is_ascii_alphanumeric() || "-_".contains(c)),
                    "label '{label}' must be letters, digits, '-' or '_'"
                );
                Some(Variant {
                    label: label.to_string(),
                    base: base.clone(),
                })
            }
        };
        let config_name = match &variant {
            Some(v) => format!("{base}-{}", v.label),
            None => base,
        };
        let mut table = TrainConfig::load_table(&path)?;
        for (key, value) in grid_overrides.iter().chain(block_overrides) {
            set_dotted(&mut table, key, value.clone())?;
        }
        let id = format!("{config_name}-t{train_terrains}-s{seed}");
        let dir = root.join(&id);
        let path_string = |p: PathBuf| toml::Value::String(p.to_string_lossy().into_owned());
        table.insert("name".into(), toml::Value::String(id.clone()));
        table.insert(
            "train_terrains".into(),
            toml::Value::Integer(train_terrains as i64),
        );
        table.insert("seed".into(), toml::Value::Integer(seed as i64));
        table.insert("models_dir".into(), path_string(dir.join("models")));
        table.insert("runs_dir".into(), path_string(dir.join("runs")));
        let config_text = toml::to_string(&table)?;
        let config = TrainConfig::parse(
            &config_text,
            &format!("cell {id} (from {})", path.display()),
        )?;
        Ok(Self {
            id,
            config_name,
            variant,
            train_terrains,
            seed,
            config_text,
            config,
        })
    }

    /// The run's checkpoints and state.
    pub fn model_dir(&self) -> PathBuf {
        self.config.models_dir.join(&self.config.name)
    }

    /// The run's log directory (TensorBoard events, `metrics.jsonl`).
    pub fn log_dir(&self) -> PathBuf {
        self.config.runs_dir.join(&self.config.name)
    }
}

/// The config keys in which the `config.toml` at `path` (written when the cell began)
/// differs from the cell the grid makes now, its location aside; none if there is none.
fn stale_keys(cell: &Cell, path: &Path) -> Result<Vec<String>> {
    if !path.is_file() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path)?;
    let ran = TrainConfig::parse(&text, &path.display().to_string())?;
    Ok(ran
        .differing_keys(&cell.config)?
        .into_iter()
        .filter(|k| !LOCATION_KEYS.contains(&k.as_str()))
        .collect())
}

/// `table["a"]["b"] = value` for the key `"a.b"`; the tables must exist or are made.
fn set_dotted(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<()> {
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts
        .pop()
        .filter(|k| !k.is_empty())
        .with_context(|| format!("bad override key '{key}'"))?;
    let mut here = table;
    for p in parts {
        here = here
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .with_context(|| format!("override key '{key}': '{p}' is not a table"))?;
    }
    here.insert(last.to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dotted_overrides_reach_nested_tables() {
        let mut t: toml::Table = toml::from_str("a = 1\n[gps]\niterations = 10\n").unwrap();
        set_dotted(&mut t, "gps.iterations", toml::Value::Integer(3)).unwrap();
        set_dotted(&mut t, "dagger.rounds", toml::Value::Integer(0)).unwrap();
        assert_eq!(t["gps"]["iterations"].as_integer(), Some(3));
        assert_eq!(t["dagger"]["rounds"].as_integer(), Some(0));
        assert!(set_dotted(&mut t, "a.b", toml::Value::Integer(0)).is_err());
        assert!(set_dotted(&mut t, "gps.", toml::Value::Integer(0)).is_err());
    }
}
