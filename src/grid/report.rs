//! The grid's report: the finished cells grouped by (config, training terrains) with
//! the mean and 95% interval over seeds, as `results.json`, a markdown table and a
//! chart in the style of the paper's Figure 2 (success against the number of training
//! terrains, one line per network; training and test; soft and hard units apart).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, anyhow, ensure};
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;

use super::interval::Interval;
use super::{CellResult, Grid, Status};

/// One (config, training terrains) group of cells.
#[derive(Debug, Clone, Serialize)]
pub struct Group {
    pub config: String,
    /// A labelled block's variant (`dropout20`), if the cells are one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// The network, e.g. `deep50`.
    pub network: String,
    /// `softplus` or `relu`.
    pub units: String,
    /// The initialization's recipe: `paper` or `dagger`.
    pub recipe: String,
    pub train_terrains: usize,
    pub seeds: Vec<u64>,
    pub train_success: Interval,
    pub val_success: Interval,
    pub test_success: Interval,
    /// θ⁰'s validation and test success, where every cell of the group has it.
    pub initial_val_success: Option<Interval>,
    pub initial_test_success: Option<Interval>,
    pub test_speed: f64,
    pub median_seconds: f64,
    /// The median CPU time of the cells that recorded it (none if none did).
    pub median_cpu_seconds: Option<f64>,
    pub peak_memory_bytes: u64,
}

/// Groups the results by config and number of training terrains, in the order they
/// come.
pub fn groups(results: &[CellResult]) -> Vec<Group> {
    let mut order: Vec<(String, usize)> = Vec::new();
    let mut by: BTreeMap<(String, usize), Vec<&CellResult>> = BTreeMap::new();
    for r in results {
        let key = (r.config.clone(), r.train_terrains);
        if !by.contains_key(&key) {
            order.push(key.clone());
        }
        by.entry(key).or_default().push(r);
    }
    order
        .into_iter()
        .map(|key| {
            let cells = &by[&key];
            let values = |f: fn(&CellResult) -> f64| cells.iter().map(|c| f(c)).collect::<Vec<_>>();
            let (network, units) = cells[0].network_and_units();
            let median = |mut v: Vec<f64>| {
                v.sort_by(f64::total_cmp);
                v.get(v.len() / 2).copied()
            };
            let cpu: Vec<f64> = cells.iter().filter_map(|c| c.cpu_seconds).collect();
            let initial = |f: fn(&super::Success) -> f64| {
                let v: Option<Vec<f64>> = cells
                    .iter()
                    .map(|c| c.initial_success.as_ref().map(f))
                    .collect();
                v.map(|v| Interval::of(&v, true))
            };
            Group {
                config: key.0.clone(),
                label: cells[0].variant.as_ref().map(|v| v.label.clone()),
                network,
                units,
                recipe: cells[0].recipe.clone(),
                train_terrains: key.1,
                seeds: cells.iter().map(|c| c.seed).collect(),
                train_success: Interval::of(&values(|c| c.train_success), true),
                val_success: Interval::of(&values(|c| c.val_success), true),
                test_success: Interval::of(&values(|c| c.test_success), true),
                initial_val_success: initial(|s| s.val),
                initial_test_success: initial(|s| s.test),
                test_speed: values(|c| c.test_speed).iter().sum::<f64>() / cells.len() as f64,
                median_seconds: median(values(|c| c.seconds)).expect("a group has cells"),
                median_cpu_seconds: median(cpu),
                peak_memory_bytes: cells.iter().map(|c| c.peak_memory_bytes).max().unwrap_or(0),
            }
        })
        .collect()
}

/// The markdown table, one row per group.
pub fn markdown(groups: &[Group]) -> String {
    let cell = |i: &Interval, n: usize| i.show(n, 2, false);
    // A column for the variant where a grid has labelled blocks.
    let labelled = groups.iter().any(|g| g.label.is_some());
    let mut s = String::from(if labelled {
        "| network | variant | units | recipe | training terrains | seeds | train success | validation success | test success | θ⁰ validation / test | test speed (m/s) | median wall time (s) | median CPU time (s) | peak memory (GB) |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    } else {
        "| network | units | recipe | training terrains | seeds | train success | validation success | test success | θ⁰ validation / test | test speed (m/s) | median wall time (s) | median CPU time (s) | peak memory (GB) |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    });
    for g in groups {
        let n = g.seeds.len();
        let network = match (&g.label, labelled) {
            (Some(label), _) => format!("{} | {label}", g.network),
            (None, true) => format!("{} | –", g.network),
            (None, false) => g.network.clone(),
        };
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.2} | {:.0} | {} | {:.2} |\n",
            network,
            g.units,
            g.recipe,
            g.train_terrains,
            n,
            cell(&g.train_success, n),
            cell(&g.val_success, n),
            cell(&g.test_success, n),
            match (&g.initial_val_success, &g.initial_test_success) {
                (Some(v), Some(t)) => format!("{:.2} / {:.2}", v.mean, t.mean),
                _ => "–".to_string(),
            },
            g.test_speed,
            g.median_seconds,
            g.median_cpu_seconds
                .map_or_else(|| "–".to_string(), |s| format!("{s:.0}")),
            g.peak_memory_bytes as f64 / 1e9,
        );
    }
    s
}

/// Writes `results.json`, `table.md`, `chart.png`, `chart.svg` and each finished cell's
/// record (`cells/<id>/`: its `result.json`, the `config.toml` it ran with, its best
/// checkpoint `best.bpk` with its `policy.json`, its `metrics.jsonl`) to `out`, and,
/// for the cells with a `metrics.jsonl`, the importance weights' diagnosis
/// (`diagnosis.md`, `diagnosis` in `results.json`). Returns the number of
/// finished cells and of all cells.
pub fn write(grid: &Grid, out: &Path) -> Result<(usize, usize)> {
    grid.refuse_stale()?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    // Every cell's status read once, so a cell finishing meanwhile cannot make the
    // checkpoints disagree with the results.
    let (mut results, mut finished, mut missing) = (Vec::new(), Vec::new(), Vec::new());
    for cell in &grid.cells {
        match grid.status(cell)? {
            Status::Done(mut r) => {
                if r.initial_success.is_none() {
                    r.initial_success = super::initial_success(&cell.model_dir());
                }
                results.push(*r);
                finished.push(cell);
            }
            Status::Corrupt(why) => {
                eprintln!(
                    "cell {} is corrupt, so it is left out of the report: {why}",
                    cell.id
                );
                missing.push(cell.id.as_str());
            }
            _ => missing.push(cell.id.as_str()),
        }
    }
    ensure!(
        !results.is_empty(),
        "no cell of grid {} has finished",
        grid.name
    );
    let groups = groups(&results);
    let comparison = match &grid.baseline {
        Some(record) => {
            let baseline = super::compare::baseline_cells(record, grid.baseline_label.as_deref())?;
            Some(super::compare::compare(&results, &baseline))
        }
        None => None,
    };
    let mut json = serde_json::json!({
        "grid": grid.name,
        "cells_total": grid.cells.len(),
        "cells_finished": results.len(),
        "cells_missing": missing,
        "cells": results,
        "groups": groups,
        // Cores held × wall time, as a cluster bills it; a cell that shared its cores
        // or was paused counts more here than it computed.
        "core_hours": results.iter().map(|r| r.seconds * r.threads as f64).sum::<f64>() / 3600.0,
        // The CPU time the cells' processes used, over the cells that recorded it.
        "cpu_hours": results.iter().filter_map(|r| r.cpu_seconds).fold(0.0, |a, b| a + b) / 3600.0,
        "cells_with_cpu_hours": results.iter().filter(|r| r.cpu_seconds.is_some()).count(),
    });
    if let Some((pairs, comparisons)) = &comparison {
        json["baseline"] = serde_json::json!(grid.baseline);
        json["paired"] = serde_json::to_value(pairs)?;
        json["comparison"] = serde_json::to_value(comparisons)?;
        crate::io::write_atomic(
            &out.join("comparison.md"),
            super::compare::markdown(comparisons).as_bytes(),
        )?;
        if !pairs.is_empty() {
            super::compare::chart(&out.join("comparison.png"), pairs)?;
            super::compare::chart(&out.join("comparison.svg"), pairs)?;
        }
    }
    crate::io::write_atomic(&out.join("table.md"), markdown(&groups).as_bytes())?;
    chart(&out.join("chart.png"), &groups)?;
    chart(&out.join("chart.svg"), &groups)?;
    let mut diagnoses = Vec::new();
    for (cell, result) in finished.iter().zip(&results) {
        let dir = out.join("cells").join(&cell.id);
        std::fs::create_dir_all(&dir)?;
        let files = [
            (grid.checkpoint_dir(cell), "best.bpk"),
            (grid.checkpoint_dir(cell), "policy.json"),
            (grid.result_dir(cell), "config.toml"),
        ];
        for (from, file) in files {
            let from = from.join(file);
            let bytes =
                std::fs::read(&from).with_context(|| format!("cannot read {}", from.display()))?;
            crate::io::write_atomic(&dir.join(file), &bytes)?;
        }
        crate::io::write_atomic(
            &dir.join("result.json"),
            serde_json::to_string_pretty(result)?.as_bytes(),
        )?;
        // Every iteration's numbers, the importance weights' shares among them (tens of
        // KB; the event files and pictures stay out): from the cell's own run, else from
        // the record. A cell recorded before they were kept has none.
        let metrics = if grid.result_dir(cell) == grid.cell_dir(cell) {
            cell.log_dir().join("metrics.jsonl")
        } else {
            grid.result_dir(cell).join("metrics.jsonl")
        };
        if metrics.is_file() {
            let text = std::fs::read_to_string(&metrics)
                .with_context(|| format!("cannot read {}", metrics.display()))?;
            crate::io::write_atomic(&dir.join("metrics.jsonl"), text.as_bytes())?;
            diagnoses.push(super::diagnosis::CellDiagnosis::of(result, &text)?);
        }
    }
    if !diagnoses.is_empty() {
        json["diagnosis"] = serde_json::to_value(&diagnoses)?;
        crate::io::write_atomic(
            &out.join("diagnosis.md"),
            super::diagnosis::markdown(&diagnoses).as_bytes(),
        )?;
    }
    crate::io::write_atomic(
        &out.join("results.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    Ok((results.len(), grid.cells.len()))
}

const SIZE: (u32, u32) = (1200, 940);
const LEGEND_HEIGHT: u32 = 40;

/// The Figure-2 chart, `.png` or `.svg` by the file name.
pub fn chart(path: &Path, groups: &[Group]) -> Result<()> {
    crate::render::register_fonts();
    crate::render::write_picture(
        path,
        SIZE,
        |root| draw(root, groups),
        |root| draw(root, groups),
    )
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, groups: &[Group]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let mut networks: Vec<&str> = groups.iter().map(|g| g.network.as_str()).collect();
    networks.sort_by_key(|n| {
        NETWORK_ORDER
            .iter()
            .position(|o| o == n)
            .unwrap_or(usize::MAX)
    });
    networks.dedup();
    let max_terrains = groups
        .iter()
        .map(|g| g.train_terrains)
        .max()
        .unwrap_or(10)
        .max(2);
    let panels = [
        ("softplus", "train", "soft units: training terrains"),
        ("softplus", "test", "soft units: test terrains"),
        ("relu", "train", "hard units: training terrains"),
        ("relu", "test", "hard units: test terrains"),
    ];
    // One legend for the four panels, in a strip above them: inside a panel it hid points.
    let (legend, panels_area) = root.split_vertically(LEGEND_HEIGHT);
    let slot = SIZE.0 as i32 / networks.len().max(1) as i32;
    for (k, network) in networks.iter().enumerate() {
        let color = Palette99::pick(k).to_rgba();
        let (x, y) = (k as i32 * slot + slot / 4, LEGEND_HEIGHT as i32 / 2);
        legend
            .draw(&PathElement::new(
                vec![(x, y), (x + 28, y)],
                color.stroke_width(3),
            ))
            .map_err(err)?;
        legend
            .draw(&Circle::new((x + 14, y), 4, color.filled()))
            .map_err(err)?;
        legend
            .draw(&Text::new(
                network.to_string(),
                (x + 36, y - 8),
                ("sans-serif", 16),
            ))
            .map_err(err)?;
    }
    for (area, (units, set, title)) in panels_area.split_evenly((2, 2)).iter().zip(panels) {
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(0.5..max_terrains as f64 + 0.5, 0.0..1.02)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("training terrains")
            .y_desc("success rate")
            .x_labels(max_terrains.min(10))
            .x_label_formatter(&|x| format!("{x:.0}"))
            .draw()
            .map_err(err)?;
        for (k, network) in networks.iter().enumerate() {
            let color = Palette99::pick(k).to_rgba();
            // A small offset per network keeps the interval bars apart.
            let dx = (k as f64 - (networks.len() as f64 - 1.0) / 2.0) * 0.08;
            let mut points: Vec<(f64, Interval)> = groups
                .iter()
                .filter(|g| g.units == units && g.network == *network)
                .map(|g| {
                    let i = if set == "train" {
                        g.train_success
                    } else {
                        g.test_success
                    };
                    (g.train_terrains as f64 + dx, i)
                })
                .collect();
            if points.is_empty() {
                continue;
            }
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            chart
                .draw_series(LineSeries::new(
                    points.iter().map(|(x, i)| (*x, i.mean)),
                    color.stroke_width(2),
                ))
                .map_err(err)?;
            chart
                .draw_series(
                    points
                        .iter()
                        .map(|(x, i)| Circle::new((*x, i.mean), 4, color.filled())),
                )
                .map_err(err)?;
            chart
                .draw_series(
                    points
                        .iter()
                        .filter(|(_, i)| i.high > i.low)
                        .flat_map(|(x, i)| {
                            let cap = 0.05;
                            [
                                vec![(*x, i.low), (*x, i.high)],
                                vec![(x - cap, i.low), (x + cap, i.low)],
                                vec![(x - cap, i.high), (x + cap, i.high)],
                            ]
                        })
                        .map(|line| PathElement::new(line, color.stroke_width(1))),
                )
                .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The paper's order of the networks in its legend.
const NETWORK_ORDER: [&str; 6] = crate::policy::PolicyConfig::PRESETS;

#[cfg(test)]
mod tests {
    use super::*;

    fn result(config: &str, arch: &str, k: usize, seed: u64, test: f64) -> CellResult {
        CellResult {
            id: format!("{config}-t{k}-s{seed}"),
            config: config.into(),
            architecture: arch.into(),
            recipe: "dagger".into(),
            train_terrains: k,
            seed,
            train_success: 1.0,
            val_success: 0.5,
            test_success: test,
            test_speed: 1.0,
            best_iteration: 1,
            initial_estimate: -2.0,
            final_estimate: -1.0,
            seconds: 100.0 * (seed + 1) as f64,
            cpu_seconds: Some(150.0 * (seed + 1) as f64),
            peak_memory_bytes: 1_000_000_000 * (seed + 1),
            threads: 2,
            initial_success: Some(super::super::Success {
                train: 0.8,
                val: 0.4 + 0.1 * seed as f64,
                test: test - 0.1,
            }),
            variant: None,
            on_policy_samples: None,
        }
    }

    #[test]
    fn groups_pool_the_seeds_of_a_config_and_terrain_count() {
        let results = vec![
            result("deep50", "deep50-softplus", 10, 0, 0.2),
            result("deep50", "deep50-softplus", 1, 0, 0.1),
            result("deep50", "deep50-softplus", 10, 1, 0.4),
            // A cell from before CPU time was recorded, and without θ⁰'s success.
            CellResult {
                cpu_seconds: None,
                initial_success: None,
                ..result("rnn20-relu", "rnn20-relu", 10, 0, 0.3)
            },
        ];
        let g = groups(&results);
        assert_eq!(g.len(), 3);
        assert_eq!(
            (
                g[0].network.as_str(),
                g[0].units.as_str(),
                g[0].train_terrains
            ),
            ("deep50", "softplus", 10)
        );
        assert_eq!(g[0].seeds, vec![0, 1]);
        assert!((g[0].test_success.mean - 0.3).abs() < 1e-12);
        assert_eq!(g[0].median_seconds, 200.0);
        assert_eq!(g[0].median_cpu_seconds, Some(300.0));
        assert_eq!(g[2].median_cpu_seconds, None);
        // θ⁰: validation 0.4 and 0.5 over the two seeds, test 0.1 and 0.3.
        let v = g[0].initial_val_success.unwrap();
        assert!((v.mean - 0.45).abs() < 1e-12 && v.low < v.mean && v.high > v.mean);
        assert!((g[0].initial_test_success.unwrap().mean - 0.2).abs() < 1e-12);
        assert_eq!(g[2].initial_val_success, None);
        assert_eq!(g[0].peak_memory_bytes, 2_000_000_000);
        assert_eq!(
            (g[2].network.as_str(), g[2].units.as_str()),
            ("rnn20", "relu")
        );
        let table = markdown(&g);
        assert_eq!(table.lines().count(), 2 + 3);
        assert!(
            table.contains("| deep50 | softplus | dagger | 10 | 2 |"),
            "{table}"
        );
        assert!(
            table.contains("| 0.45 / 0.20 | 1.00 | 200 | 300 | 2.00 |"),
            "{table}"
        );
        assert!(table.contains("| – | 1.00 | 100 | – | 1.00 |"), "{table}");
    }
}
