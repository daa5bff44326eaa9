//! Reading a config: a file found by path or by name in `experiments/`, its chain of
//! `base = "other.toml"` merged table by table, parsed into [`TrainConfig`] and checked;
//! and the comparison of two configs key by key, which a resume and the grid's stale
//! check use.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};

use super::TrainConfig;

impl TrainConfig {
    /// Parses and checks a config; `source` names it in error messages.
    pub fn parse(text: &str, source: &str) -> Result<Self> {
        let config: Self =
            toml::from_str(text).with_context(|| format!("invalid config {source}"))?;
        config
            .validate()
            .with_context(|| format!("invalid config {source}"))?;
        Ok(config)
    }

    /// Reads a config file. A bare name that is not a path is looked up in
    /// `experiments/` (`deep50.toml` or `deep50`).
    pub fn load(name: &str) -> Result<(Self, PathBuf)> {
        let path = Self::resolve(name)?;
        let table = Self::load_table(&path)?;
        let text = toml::to_string(&table)?;
        Ok((Self::parse(&text, &path.display().to_string())?, path))
    }

    /// A config file as a TOML table with its `base = "other.toml"` resolved: the base's
    /// table (itself possibly based on another; looked up beside the file, then as
    /// [`Self::resolve`] does) with this file's keys merged over it, table by table.
    pub fn load_table(path: &Path) -> Result<toml::Table> {
        fn merge(into: &mut toml::Table, from: toml::Table) {
            for (k, v) in from {
                match (into.get_mut(&k), v) {
                    (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
                    (_, v) => {
                        into.insert(k, v);
                    }
                }
            }
        }
        let mut chain = vec![path.to_path_buf()];
        let mut tables = Vec::new();
        loop {
            let here = chain.last().expect("a file").clone();
            let text = std::fs::read_to_string(&here)
                .with_context(|| format!("cannot read config {}", here.display()))?;
            let mut table: toml::Table = toml::from_str(&text)
                .with_context(|| format!("invalid config {}", here.display()))?;
            let base = table.remove("base");
            tables.push(table);
            let Some(base) = base else { break };
            let base = base.as_str().with_context(|| {
                format!("in {}: base must be a config file name", here.display())
            })?;
            let beside = here.with_file_name(base);
            let next = if beside.is_file() {
                beside
            } else {
                Self::resolve(base).with_context(|| format!("the base of {}", here.display()))?
            };
            ensure!(
                chain.len() < 8 && !chain.contains(&next),
                "config {} has a cycle of bases (or more than 8)",
                path.display()
            );
            chain.push(next);
        }
        let mut merged = toml::Table::new();
        for t in tables.into_iter().rev() {
            merge(&mut merged, t);
        }
        Ok(merged)
    }

    /// The keys (dotted paths, `gps.iterations`) whose values differ between two
    /// configs, in order.
    pub fn differing_keys(&self, other: &Self) -> Result<Vec<String>> {
        fn walk(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
            use serde_json::Value::Object;
            match (a, b) {
                (Object(x), Object(y)) => {
                    let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                    keys.sort();
                    keys.dedup();
                    let null = serde_json::Value::Null;
                    for k in keys {
                        let sub = if path.is_empty() {
                            k.clone()
                        } else {
                            format!("{path}.{k}")
                        };
                        walk(
                            &sub,
                            x.get(k).unwrap_or(&null),
                            y.get(k).unwrap_or(&null),
                            out,
                        );
                    }
                }
                _ if a != b => out.push(path.to_string()),
                _ => {}
            }
        }
        let mut out = Vec::new();
        walk(
            "",
            &serde_json::to_value(self)?,
            &serde_json::to_value(other)?,
            &mut out,
        );
        Ok(out)
    }

    pub fn resolve(name: &str) -> Result<PathBuf> {
        let direct = PathBuf::from(name);
        if direct.is_file() {
            return Ok(direct);
        }
        let experiments = crate::data::dir()?;
        for candidate in [
            experiments.join(name),
            experiments.join(format!("{name}.toml")),
        ] {
            if candidate.is_file() {
                return Ok(candidate);
            }
        }
        bail!(
            "config '{name}' not found (neither a file nor experiments/{name}); the experiments are: {}",
            list_experiments(&experiments).join(", ")
        )
    }
}

fn list_experiments(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.ends_with(".toml").then_some(name)
        })
        .collect();
    names.sort();
    names
}
