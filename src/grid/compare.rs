//! A grid's variants against a baseline grid (`baseline = "<record>"` in the grid file):
//! each labelled cell (`deep50-dropout-t10-s0`) is paired with the baseline's cell of
//! the same config, training terrains and seed (`deep50-t10-s0`), and the paired
//! differences in training, validation and test success are summarized per method, per
//! unit type and overall, with their mean and 95% interval (Student's t over the
//! pairs). The baseline is read from its record, never trained again. Each method and
//! its baseline are also measured against their supervised start θ⁰ (GPS's own gain):
//! θ\* − θ⁰ of every pair whose cells recorded θ⁰. The paper's future work asks two
//! more things of a method: whether it narrows the gap between training and held-out
//! success (the same pairs' gaps, differenced), and the seed-to-seed spread (each
//! network's standard deviation over its seeds, differenced network by network).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, anyhow, ensure};
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;

use super::CellResult;
use super::interval::Interval;

/// The finished cells of a baseline grid's record (`<record>/cells/*/result.json`).
pub fn baseline_cells(record: &Path, label: Option<&str>) -> Result<Vec<CellResult>> {
    let dir = record.join("cells");
    let mut out = Vec::new();
    let entries = std::fs::read_dir(&dir)
        .with_context(|| format!("cannot read the baseline record {}", dir.display()))?;
    for entry in entries {
        let path = entry?.path().join("result.json");
        if !path.is_file() {
            continue;
        }
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let mut result: CellResult = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a cell result", path.display()))?;
        // A labelled baseline stands for its base config, as an unlabelled one would.
        if let Some(label) = label {
            match result.variant.take() {
                Some(v) if v.label == label => result.config = v.base,
                _ => continue,
            }
        }
        out.push(result);
    }
    ensure!(
        !out.is_empty(),
        "the baseline record {} holds no cell{}",
        dir.display(),
        label.map_or(String::new(), |l| format!(" labelled '{l}'"))
    );
    out.sort_by(|a, b| a.id.cmp(&b.id));
    Ok(out)
}

/// Training, validation and test success.
type Rates = [f64; 3];

/// One labelled cell and its baseline.
#[derive(Debug, Clone, Serialize)]
pub struct Pair {
    pub method: String,
    pub config: String,
    /// e.g. `deep50`.
    pub network: String,
    /// `softplus` or `relu`.
    pub units: String,
    pub train_terrains: usize,
    pub seed: u64,
    pub baseline: Rates,
    pub variant: Rates,
    /// θ⁰'s success in the baseline's and the variant's cells (the same network when
    /// the method leaves the initialization alone), if both recorded it.
    pub baseline_initial: Option<Rates>,
    pub variant_initial: Option<Rates>,
    /// The on-policy samples each cell drew, if it counted them.
    pub baseline_samples: Option<usize>,
    pub variant_samples: Option<usize>,
}

/// The paired differences (variant − baseline) over a set of pairs.
#[derive(Debug, Clone, Serialize)]
pub struct Difference {
    pub pairs: usize,
    pub train: Interval,
    pub val: Interval,
    pub test: Interval,
}

impl Difference {
    fn of(pairs: &[&Pair]) -> Option<Self> {
        Self::between(pairs.iter().map(|p| (p.variant, p.baseline)).collect())
    }

    /// `a − b` over the pairs `(a, b)`.
    fn between(pairs: Vec<(Rates, Rates)>) -> Option<Self> {
        if pairs.is_empty() {
            return None;
        }
        let diff = |k: usize| {
            let v: Vec<f64> = pairs.iter().map(|(a, b)| a[k] - b[k]).collect();
            Interval::of(&v, false)
        };
        Some(Self {
            pairs: pairs.len(),
            train: diff(0),
            val: diff(1),
            test: diff(2),
        })
    }
}

/// The generalization gap, training success minus validation and minus test success,
/// in the baseline's cells and as the paired difference (the method's gap minus the
/// baseline's: below 0 where the method narrows it).
#[derive(Debug, Clone, Serialize)]
pub struct GapDifference {
    pub pairs: usize,
    pub baseline_train_minus_val: Interval,
    pub baseline_train_minus_test: Interval,
    pub train_minus_val: Interval,
    pub train_minus_test: Interval,
}

impl GapDifference {
    fn of(pairs: &[&Pair]) -> Option<Self> {
        if pairs.is_empty() {
            return None;
        }
        let gap = |r: &Rates, k: usize| r[0] - r[k];
        let over = |f: &dyn Fn(&Pair) -> f64| {
            let v: Vec<f64> = pairs.iter().map(|p| f(p)).collect();
            Interval::of(&v, false)
        };
        Some(Self {
            pairs: pairs.len(),
            baseline_train_minus_val: over(&|p| gap(&p.baseline, 1)),
            baseline_train_minus_test: over(&|p| gap(&p.baseline, 2)),
            train_minus_val: over(&|p| gap(&p.variant, 1) - gap(&p.baseline, 1)),
            train_minus_test: over(&|p| gap(&p.variant, 2) - gap(&p.baseline, 2)),
        })
    }
}

/// The seed-to-seed spread: for each network with at least two paired seeds, the
/// standard deviation over those seeds of each success, in the baseline's cells and as
/// the method's minus the baseline's; summarized over the networks.
#[derive(Debug, Clone, Serialize)]
pub struct SpreadDifference {
    /// Networks (config and terrain count) with two or more paired seeds.
    pub networks: usize,
    pub seeds_per_network: Vec<usize>,
    pub baseline: [Interval; 3],
    /// Method's spread − baseline's, for training, validation and test success.
    pub difference: Difference,
}

impl SpreadDifference {
    fn of(pairs: &[&Pair]) -> Option<Self> {
        let mut by_network: BTreeMap<(&str, usize), Vec<&Pair>> = BTreeMap::new();
        for p in pairs {
            by_network
                .entry((p.config.as_str(), p.train_terrains))
                .or_default()
                .push(p);
        }
        let networks: Vec<&Vec<&Pair>> = by_network.values().filter(|ps| ps.len() >= 2).collect();
        if networks.is_empty() {
            return None;
        }
        let sd = |ps: &[&Pair], side: fn(&Pair) -> Rates| -> Rates {
            std::array::from_fn(|k| standard_deviation(ps.iter().map(|p| side(p)[k])))
        };
        let sds: Vec<(Rates, Rates)> = networks
            .iter()
            .map(|ps| (sd(ps, |p| p.variant), sd(ps, |p| p.baseline)))
            .collect();
        let baseline = std::array::from_fn(|k| {
            let v: Vec<f64> = sds.iter().map(|(_, b)| b[k]).collect();
            Interval::of(&v, false)
        });
        Some(Self {
            networks: networks.len(),
            seeds_per_network: networks.iter().map(|ps| ps.len()).collect(),
            baseline,
            difference: Difference::between(sds)?,
        })
    }
}

/// The on-policy samples drawn, over the pairs whose cells both counted them: each
/// side's mean and the paired difference. Both sides run the same iterations with the
/// same draw per iteration; a rejected step samples θ\* again, so the counts differ by
/// how often each side rejected.
#[derive(Debug, Clone, Serialize)]
pub struct SampleCount {
    pub pairs: usize,
    pub baseline: Interval,
    pub method: Interval,
    pub difference: Interval,
}

impl SampleCount {
    fn of(pairs: &[&Pair]) -> Option<Self> {
        let counted: Vec<(f64, f64)> = pairs
            .iter()
            .filter_map(|p| Some((p.variant_samples? as f64, p.baseline_samples? as f64)))
            .collect();
        if counted.is_empty() {
            return None;
        }
        let over = |f: fn(&(f64, f64)) -> f64| {
            Interval::of(&counted.iter().map(f).collect::<Vec<_>>(), false)
        };
        Some(Self {
            pairs: counted.len(),
            baseline: over(|(_, b)| *b),
            method: over(|(m, _)| *m),
            difference: over(|(m, b)| m - b),
        })
    }
}

/// The sample standard deviation (n − 1), as the seeds' intervals use.
fn standard_deviation(values: impl Iterator<Item = f64> + Clone) -> f64 {
    let n = values.clone().count() as f64;
    let mean = values.clone().sum::<f64>() / n;
    (values.map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
}

/// One method (a label) against the baseline, at one number of training terrains.
#[derive(Debug, Clone, Serialize)]
pub struct MethodComparison {
    pub method: String,
    pub train_terrains: usize,
    pub overall: Option<Difference>,
    pub soft_units: Option<Difference>,
    pub hard_units: Option<Difference>,
    /// θ\* − θ⁰ over the pairs with both θ⁰ recorded: the method's cells, and the
    /// baseline's cells of the same pairs.
    pub method_over_initial: Option<Difference>,
    pub baseline_over_initial: Option<Difference>,
    /// The gap between training and held-out success, overall and per unit type.
    pub gap: Option<GapDifference>,
    pub soft_units_gap: Option<GapDifference>,
    pub hard_units_gap: Option<GapDifference>,
    /// The seed-to-seed spread over the networks with two or more paired seeds.
    pub spread: Option<SpreadDifference>,
    /// The on-policy samples drawn by the method's and the baseline's cells.
    pub samples: Option<SampleCount>,
    /// Labelled cells with no baseline cell of the same config, terrains and seed.
    pub unpaired: Vec<String>,
}

/// Pairs every labelled result with its baseline, and compares each method.
pub fn compare(
    results: &[CellResult],
    baseline: &[CellResult],
) -> (Vec<Pair>, Vec<MethodComparison>) {
    let by_key: BTreeMap<(&str, usize, u64), &CellResult> = baseline
        .iter()
        .filter(|b| b.variant.is_none())
        .map(|b| ((b.config.as_str(), b.train_terrains, b.seed), b))
        .collect();
    let success = |r: &CellResult| [r.train_success, r.val_success, r.test_success];
    let initial = |r: &CellResult| r.initial_success.as_ref().map(|s| [s.train, s.val, s.test]);
    let mut pairs = Vec::new();
    let mut unpaired: BTreeMap<(String, usize), Vec<String>> = BTreeMap::new();
    let mut methods: Vec<(String, usize)> = Vec::new();
    for r in results {
        let Some(variant) = &r.variant else { continue };
        let key = (variant.label.clone(), r.train_terrains);
        if !methods.contains(&key) {
            methods.push(key.clone());
        }
        match by_key.get(&(variant.base.as_str(), r.train_terrains, r.seed)) {
            Some(b) => {
                let (network, units) = r.network_and_units();
                pairs.push(Pair {
                    method: variant.label.clone(),
                    config: variant.base.clone(),
                    network,
                    units,
                    train_terrains: r.train_terrains,
                    seed: r.seed,
                    baseline: success(b),
                    variant: success(r),
                    baseline_initial: initial(b),
                    variant_initial: initial(r),
                    baseline_samples: b.on_policy_samples,
                    variant_samples: r.on_policy_samples,
                });
            }
            None => unpaired.entry(key).or_default().push(r.id.clone()),
        }
    }
    let comparisons = methods
        .into_iter()
        .map(|(method, k)| {
            let chosen = |units: Option<&str>| -> Vec<&Pair> {
                pairs
                    .iter()
                    .filter(|p| p.method == method && p.train_terrains == k)
                    .filter(|p| units.is_none_or(|u| p.units == u))
                    .collect()
            };
            let of = |units: Option<&str>| Difference::of(&chosen(units));
            let gap = |units: Option<&str>| GapDifference::of(&chosen(units));
            let with_initial: Vec<&Pair> = pairs
                .iter()
                .filter(|p| p.method == method && p.train_terrains == k)
                .filter(|p| p.baseline_initial.is_some() && p.variant_initial.is_some())
                .collect();
            let over = |start: fn(&Pair) -> Rates, end: fn(&Pair) -> Rates| {
                Difference::between(with_initial.iter().map(|p| (end(p), start(p))).collect())
            };
            MethodComparison {
                method_over_initial: over(|p| p.variant_initial.unwrap(), |p| p.variant),
                baseline_over_initial: over(|p| p.baseline_initial.unwrap(), |p| p.baseline),
                overall: of(None),
                soft_units: of(Some("softplus")),
                hard_units: of(Some("relu")),
                gap: gap(None),
                soft_units_gap: gap(Some("softplus")),
                hard_units_gap: gap(Some("relu")),
                spread: SpreadDifference::of(&chosen(None)),
                samples: SampleCount::of(&chosen(None)),
                unpaired: unpaired.remove(&(method.clone(), k)).unwrap_or_default(),
                method,
                train_terrains: k,
            }
        })
        .collect();
    (pairs, comparisons)
}

/// The comparison as a markdown table: one row per method, terrain count and unit
/// type, each success's paired difference with its interval; then, where θ⁰ was
/// recorded, each method's and its baseline's gain over θ⁰; then the gap between
/// training and held-out success, the seed-to-seed spread, and the on-policy samples
/// drawn.
pub fn markdown(comparisons: &[MethodComparison]) -> String {
    // One row: the leading cells, then the pairs and the three differences.
    let row = |lead: String, d: &Difference| {
        let fmt = |i: &Interval| i.show(d.pairs, 3, true);
        format!(
            "| {lead} | {} | {} | {} | {} |\n",
            d.pairs,
            fmt(&d.train),
            fmt(&d.val),
            fmt(&d.test)
        )
    };
    let mut s = String::from(
        "| method | training terrains | units | pairs | Δ train success | Δ validation success | Δ test success |\n|---|---|---|---|---|---|---|\n",
    );
    for c in comparisons {
        for (units, d) in [
            ("all", &c.overall),
            ("soft", &c.soft_units),
            ("hard", &c.hard_units),
        ] {
            if let Some(d) = d {
                s += &row(format!("{} | {} | {units}", c.method, c.train_terrains), d);
            }
        }
    }
    if comparisons.iter().any(|c| c.method_over_initial.is_some()) {
        s += "\nGPS's own gain, θ\\* − θ⁰, over the same pairs (each cell against its own supervised start):\n\n| method | training terrains | cells | pairs | Δ train success | Δ validation success | Δ test success |\n|---|---|---|---|---|---|---|\n";
        for c in comparisons {
            for (cells, d) in [
                (c.method.as_str(), &c.method_over_initial),
                ("baseline", &c.baseline_over_initial),
            ] {
                if let Some(d) = d {
                    s += &row(format!("{} | {} | {cells}", c.method, c.train_terrains), d);
                }
            }
        }
    }
    if comparisons.iter().any(|c| c.gap.is_some()) {
        s += "\nThe gap between training and held-out success over the same pairs: the baseline's, and the method's minus the baseline's (below 0 where the method narrows it):\n\n| method | training terrains | units | pairs | baseline train − validation | baseline train − test | Δ (train − validation) | Δ (train − test) |\n|---|---|---|---|---|---|---|---|\n";
        for c in comparisons {
            for (units, g) in [
                ("all", &c.gap),
                ("soft", &c.soft_units_gap),
                ("hard", &c.hard_units_gap),
            ] {
                if let Some(g) = g {
                    let fmt = |i: &Interval| i.show(g.pairs, 3, true);
                    s += &format!(
                        "| {} | {} | {units} | {} | {} | {} | {} | {} |\n",
                        c.method,
                        c.train_terrains,
                        g.pairs,
                        fmt(&g.baseline_train_minus_val),
                        fmt(&g.baseline_train_minus_test),
                        fmt(&g.train_minus_val),
                        fmt(&g.train_minus_test)
                    );
                }
            }
        }
    }
    if comparisons.iter().any(|c| c.spread.is_some()) {
        s += "\nThe seed-to-seed spread: each network's standard deviation of success over its paired seeds, the baseline's (mean over the networks) and the method's minus the baseline's:\n\n| method | training terrains | networks | seeds | baseline SD train / validation / test | Δ SD train | Δ SD validation | Δ SD test |\n|---|---|---|---|---|---|---|---|\n";
        for c in comparisons {
            let Some(sp) = &c.spread else { continue };
            let d = &sp.difference;
            let fmt = |i: &Interval| i.show(sp.networks, 3, true);
            let (least, most) = (
                sp.seeds_per_network.iter().min().unwrap_or(&0),
                sp.seeds_per_network.iter().max().unwrap_or(&0),
            );
            let seeds = if least == most {
                least.to_string()
            } else {
                format!("{least}–{most}")
            };
            s += &format!(
                "| {} | {} | {} | {seeds} | {:.3} / {:.3} / {:.3} | {} | {} | {} |\n",
                c.method,
                c.train_terrains,
                sp.networks,
                sp.baseline[0].mean,
                sp.baseline[1].mean,
                sp.baseline[2].mean,
                fmt(&d.train),
                fmt(&d.val),
                fmt(&d.test)
            );
        }
    }
    if comparisons.iter().any(|c| c.samples.is_some()) {
        s += "\nThe on-policy samples drawn, over the pairs whose cells both counted them (the same iterations and draw per iteration on both sides; each rejected step samples θ\\* again):\n\n| method | training terrains | pairs | baseline | method | Δ |\n|---|---|---|---|---|---|\n";
        for c in comparisons {
            let Some(n) = &c.samples else { continue };
            s += &format!(
                "| {} | {} | {} | {} | {} | {} |\n",
                c.method,
                c.train_terrains,
                n.pairs,
                n.baseline.show(n.pairs, 0, false),
                n.method.show(n.pairs, 0, false),
                n.difference.show(n.pairs, 0, true)
            );
        }
    }
    s
}

const SIZE: (u32, u32) = (1800, 900);

/// One row per network (and terrain count), the baseline and each method side by side
/// with their mean success over the paired seeds and its 95% interval, for training,
/// validation (where a method is chosen) and test success: `.png` or `.svg` by the
/// file name.
pub fn chart(path: &Path, pairs: &[Pair]) -> Result<()> {
    ensure!(!pairs.is_empty(), "no paired cells to chart");
    crate::render::register_fonts();
    crate::render::write_picture(
        path,
        SIZE,
        |root| draw(root, pairs),
        |root| draw(root, pairs),
    )
}

/// Where series `s` of `n` sits within its row: evenly over the middle 80%, so that the
/// rows' series never mix however many methods there are.
fn series_offset(s: usize, n: usize) -> f64 {
    let step = 0.8 / n.max(1) as f64;
    (s as f64 - (n as f64 - 1.0) / 2.0) * step
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, pairs: &[Pair]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    // Rows: (network, units, terrains) in the order they come; series: the baseline,
    // then each method.
    let mut rows: Vec<(String, String, usize)> = Vec::new();
    let mut methods: Vec<String> = Vec::new();
    for p in pairs {
        let row = (p.network.clone(), p.units.clone(), p.train_terrains);
        if !rows.contains(&row) {
            rows.push(row);
        }
        if !methods.contains(&p.method) {
            methods.push(p.method.clone());
        }
    }
    let series: Vec<String> = std::iter::once("baseline".to_string())
        .chain(methods.iter().cloned())
        .collect();
    let panels = root.split_evenly((1, 3));
    for (panel, (k, title)) in panels.iter().zip([
        (0, "training success"),
        (1, "validation success"),
        (2, "test success"),
    ]) {
        let mut chart = ChartBuilder::on(panel)
            .caption(title, ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(170)
            .build_cartesian_2d(0.0..1.0, -0.5..rows.len() as f64 - 0.5)
            .map_err(err)?;
        let labels: Vec<String> = rows
            .iter()
            .map(|(n, u, t)| format!("{n} {u} ({t})"))
            .collect();
        chart
            .configure_mesh()
            .y_labels(rows.len())
            .y_label_formatter(&|y| {
                let i = y.round();
                if (y - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
                    labels[i as usize].clone()
                } else {
                    String::new()
                }
            })
            .x_desc("success (mean over paired seeds, 95% interval)")
            .draw()
            .map_err(err)?;
        for (s, name) in series.iter().enumerate() {
            let color = Palette99::pick(s).to_rgba();
            let offset = series_offset(s, series.len());
            let mut points = Vec::new();
            for (r, row) in rows.iter().enumerate() {
                let chosen: Vec<&Pair> = pairs
                    .iter()
                    .filter(|p| {
                        (&p.network, &p.units, &p.train_terrains) == (&row.0, &row.1, &row.2)
                    })
                    .filter(|p| s == 0 || p.method == *name)
                    .collect();
                let mut values: Vec<(u64, f64)> = chosen
                    .iter()
                    .map(|p| (p.seed, if s == 0 { p.baseline[k] } else { p.variant[k] }))
                    .collect();
                // The baseline once per seed, however many methods pair with it.
                values.sort_by_key(|v| v.0);
                values.dedup_by_key(|v| v.0);
                if values.is_empty() {
                    continue;
                }
                let v: Vec<f64> = values.iter().map(|v| v.1).collect();
                let i = Interval::of(&v, true);
                let y = r as f64 + offset;
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(i.low, y), (i.high, y)],
                        color.stroke_width(2),
                    )))
                    .map_err(err)?;
                points.push((i.mean, y));
            }
            chart
                .draw_series(points.iter().map(|&p| Circle::new(p, 5, color.filled())))
                .map_err(err)?
                .label(name.clone())
                .legend(move |(x, y)| Circle::new((x + 8, y), 5, color.filled()));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerLeft)
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::Variant;
    use super::*;

    fn cell(config: &str, label: Option<&str>, seed: u64, success: [f64; 3]) -> CellResult {
        let arch = if config.ends_with("-relu") {
            format!("{}-relu", config.trim_end_matches("-relu"))
        } else {
            format!("{config}-softplus")
        };
        CellResult {
            id: format!("{config}-t10-s{seed}"),
            config: match label {
                Some(l) => format!("{config}-{l}"),
                None => config.to_string(),
            },
            architecture: arch,
            recipe: "paper".into(),
            train_terrains: 10,
            seed,
            train_success: success[0],
            val_success: success[1],
            test_success: success[2],
            test_speed: 1.0,
            best_iteration: 1,
            initial_estimate: 0.0,
            final_estimate: 0.0,
            seconds: 1.0,
            cpu_seconds: None,
            peak_memory_bytes: 0,
            threads: 1,
            initial_success: None,
            variant: label.map(|l| Variant {
                label: l.into(),
                base: config.into(),
            }),
            on_policy_samples: None,
        }
    }

    #[test]
    fn a_labelled_baseline_stands_for_its_base_config_and_pairs_with_a_variant() {
        let dir = std::env::temp_dir().join(format!("gps-baseline-label-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        let plain = cell("deep50", None, 0, [0.9, 0.9, 0.8]);
        let aware = CellResult {
            id: "deep50-failure-aware-t10-s0".into(),
            ..cell("deep50", Some("failure-aware"), 0, [0.5, 0.6, 0.7])
        };
        for c in [&plain, &aware] {
            let d = dir.join("cells").join(&c.id);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join("result.json"), serde_json::to_string(c).unwrap()).unwrap();
        }
        // Unlabelled, the record's baselines are its plain cells.
        let all = baseline_cells(&dir, None).unwrap();
        assert_eq!(all.len(), 2);
        let labelled = baseline_cells(&dir, Some("failure-aware")).unwrap();
        assert_eq!(labelled.len(), 1);
        assert_eq!(
            (labelled[0].config.as_str(), labelled[0].variant.is_none()),
            ("deep50", true)
        );
        // A variant of deep 50 pairs with the labelled cell, not the plain one.
        let variant = CellResult {
            id: "deep50-mdgps-t10-s0".into(),
            ..cell("deep50", Some("mdgps"), 0, [0.6, 0.7, 0.9])
        };
        let (pairs, _) = compare(std::slice::from_ref(&variant), &labelled);
        assert_eq!(pairs.len(), 1);
        assert_eq!(pairs[0].baseline, [0.5, 0.6, 0.7]);
        let e = baseline_cells(&dir, Some("dropout")).unwrap_err();
        assert!(format!("{e:#}").contains("labelled 'dropout'"), "{e:#}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn every_series_stays_inside_its_own_row_in_order() {
        for n in 1..=20 {
            let offsets: Vec<f64> = (0..n).map(|s| series_offset(s, n)).collect();
            assert!(offsets.iter().all(|o| o.abs() < 0.45), "{n}: {offsets:?}");
            assert!(offsets.windows(2).all(|w| w[0] < w[1]), "{n}: {offsets:?}");
            let mean = offsets.iter().sum::<f64>() / n as f64;
            assert!(mean.abs() < 1e-12, "{n}: centred on the row, {mean}");
        }
    }

    #[test]
    fn differences_pair_the_same_network_and_seed_and_split_by_units() {
        let baseline = vec![
            cell("deep50", None, 0, [0.9, 0.9, 0.8]),
            cell("deep50", None, 1, [0.7, 0.6, 0.5]),
            cell("deep50-relu", None, 0, [0.5, 0.5, 0.5]),
        ];
        let results = vec![
            cell("deep50", Some("dropout"), 0, [1.0, 0.95, 0.9]),
            cell("deep50", Some("dropout"), 1, [0.7, 0.8, 0.7]),
            cell("deep50-relu", Some("dropout"), 0, [0.4, 0.6, 0.5]),
            cell("deep50-relu", Some("dropout"), 2, [0.4, 0.6, 0.5]),
        ];
        let (pairs, comparisons) = compare(&results, &baseline);
        assert_eq!(pairs.len(), 3);
        let c = &comparisons[0];
        assert_eq!(c.unpaired, ["deep50-relu-t10-s2"]);
        let all = c.overall.as_ref().unwrap();
        // Test differences 0.1, 0.2, 0.0: mean 0.1, sd 0.1, t(2) = 4.303.
        assert!((all.test.mean - 0.1).abs() < 1e-12);
        let half = 4.303 * 0.1 / 3f64.sqrt();
        assert!(
            (all.test.high - (0.1 + half)).abs() < 1e-9,
            "{:?}",
            all.test
        );
        let soft = c.soft_units.as_ref().unwrap();
        assert_eq!(soft.pairs, 2);
        assert!((soft.train.mean - 0.05).abs() < 1e-12);
        let hard = c.hard_units.as_ref().unwrap();
        assert_eq!(hard.pairs, 1);
        assert!((hard.val.mean - 0.1).abs() < 1e-12);
        let table = markdown(&comparisons);
        assert!(table.contains("| dropout | 10 | all | 3 |"), "{table}");
        // One pair has a difference but no interval.
        let one = format!("| dropout | 10 | hard | 1 | {:+.3} |", hard.train.mean);
        assert!(table.contains(&one), "{table}");
        // No cell recorded θ⁰: no gain over it.
        assert!(c.method_over_initial.is_none() && !table.contains("θ⁰, over"));
        // θ⁰ recorded in both cells of two pairs: the gains of each side over it.
        let with_initial = |mut c: CellResult, s: [f64; 3]| {
            c.initial_success = Some(super::super::Success {
                train: s[0],
                val: s[1],
                test: s[2],
            });
            c
        };
        let baseline = vec![
            with_initial(baseline[0].clone(), [0.8, 0.8, 0.8]),
            with_initial(baseline[1].clone(), [0.5, 0.5, 0.5]),
            baseline[2].clone(),
        ];
        let results = vec![
            with_initial(results[0].clone(), [0.8, 0.8, 0.8]),
            with_initial(results[1].clone(), [0.5, 0.5, 0.5]),
            with_initial(results[2].clone(), [0.1, 0.1, 0.1]),
        ];
        let (_, comparisons) = compare(&results, &baseline);
        let c = &comparisons[0];
        let method = c.method_over_initial.as_ref().unwrap();
        let base = c.baseline_over_initial.as_ref().unwrap();
        // Validation: the method 0.95 − 0.8 and 0.8 − 0.5; the baseline 0.9 − 0.8, 0.6 − 0.5.
        assert_eq!((method.pairs, base.pairs), (2, 2));
        assert!((method.val.mean - 0.225).abs() < 1e-12, "{:?}", method.val);
        assert!((base.val.mean - 0.1).abs() < 1e-12, "{:?}", base.val);
        let table = markdown(&comparisons);
        assert!(table.contains("| dropout | 10 | baseline | 2 |"), "{table}");
        let dir = std::env::temp_dir().join(format!("compare-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        chart(&dir.join("c.svg"), &pairs).unwrap();
        let svg = std::fs::read_to_string(dir.join("c.svg")).unwrap();
        assert!(svg.contains("deep50 relu (10)") && svg.contains("dropout"));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn gaps_and_spreads_are_the_pairs_differenced_by_hand() {
        let baseline = vec![
            cell("deep50", None, 0, [0.9, 0.7, 0.6]),
            cell("deep50", None, 1, [0.8, 0.8, 0.5]),
            cell("deep50", None, 2, [1.0, 0.6, 0.4]),
            cell("deep50-relu", None, 0, [0.5, 0.5, 0.5]),
        ];
        let results = vec![
            cell("deep50", Some("dropout"), 0, [0.8, 0.7, 0.7]),
            cell("deep50", Some("dropout"), 1, [0.8, 0.8, 0.6]),
            cell("deep50", Some("dropout"), 2, [0.8, 0.6, 0.5]),
            cell("deep50-relu", Some("dropout"), 0, [0.6, 0.4, 0.5]),
        ];
        let (_, comparisons) = compare(&results, &baseline);
        let c = &comparisons[0];
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        // Train − test: the baseline's 0.3, 0.3, 0.6, 0.0; the method's 0.1, 0.2, 0.3, 0.1.
        let gap = c.gap.as_ref().unwrap();
        assert_eq!(gap.pairs, 4);
        assert!(close(gap.baseline_train_minus_test.mean, 0.3), "{gap:?}");
        assert!(close(gap.train_minus_test.mean, -0.125), "{gap:?}");
        // Train − validation: the baseline's 0.2, 0.0, 0.4, 0.0; the method's 0.1, 0.0, 0.2, 0.2.
        assert!(close(gap.baseline_train_minus_val.mean, 0.15), "{gap:?}");
        assert!(close(gap.train_minus_val.mean, -0.025), "{gap:?}");
        let soft = c.soft_units_gap.as_ref().unwrap();
        assert_eq!(soft.pairs, 3);
        assert!(close(soft.train_minus_test.mean, -0.2), "{soft:?}");
        // Differences −0.2, −0.1, −0.3: sd 0.1, t(2) = 4.303.
        let half = 4.303 * 0.1 / 3f64.sqrt();
        assert!((soft.train_minus_test.low - (-0.2 - half)).abs() < 1e-9);
        let hard = c.hard_units_gap.as_ref().unwrap();
        assert!(hard.pairs == 1 && close(hard.train_minus_test.mean, 0.1));
        // Only deep 50 has two or more seeds. Its training success spreads 0.1 in the
        // baseline (0.9, 0.8, 1.0) and 0 with the method; its test success 0.1 in both.
        let spread = c.spread.as_ref().unwrap();
        assert_eq!(
            (spread.networks, spread.seeds_per_network.clone()),
            (1, vec![3])
        );
        assert!(close(spread.baseline[0].mean, 0.1) && close(spread.baseline[2].mean, 0.1));
        assert!(close(spread.difference.train.mean, -0.1), "{spread:?}");
        assert!(spread.difference.test.mean.abs() < 1e-12, "{spread:?}");
        assert!(spread.difference.val.mean.abs() < 1e-12, "{spread:?}");
        let table = markdown(&comparisons);
        assert!(
            table.contains("| dropout | 10 | all | 4 | +0.150 ["),
            "{table}"
        );
        assert!(
            table.contains("| dropout | 10 | 1 | 3 | 0.100 / 0.100 / 0.100 | -0.100 |"),
            "{table}"
        );
        // One seed per network: no spread to compare.
        let (_, comparisons) = compare(&results[3..], &baseline);
        assert!(comparisons[0].spread.is_none() && comparisons[0].gap.is_some());
        assert!(!markdown(&comparisons).contains("seed-to-seed"));
    }

    #[test]
    fn samples_are_counted_only_over_pairs_that_counted_both_sides() {
        let counted = |mut c: CellResult, n: Option<usize>| {
            c.on_policy_samples = n;
            c
        };
        let baseline = vec![
            counted(cell("deep50", None, 0, [0.9; 3]), Some(1000)),
            counted(cell("deep50", None, 1, [0.9; 3]), Some(1200)),
            counted(cell("deep50", None, 2, [0.9; 3]), None),
        ];
        let results = vec![
            counted(cell("deep50", Some("dropout"), 0, [0.8; 3]), Some(1300)),
            counted(cell("deep50", Some("dropout"), 1, [0.8; 3]), Some(1300)),
            counted(cell("deep50", Some("dropout"), 2, [0.8; 3]), Some(5000)),
        ];
        let (_, comparisons) = compare(&results, &baseline);
        // Seed 2's baseline did not count: the two other pairs, +300 and +100.
        let n = comparisons[0].samples.as_ref().unwrap();
        assert_eq!(n.pairs, 2);
        assert_eq!((n.baseline.mean, n.method.mean), (1100.0, 1300.0));
        assert_eq!(n.difference.mean, 200.0);
        // Differences 300 and 100: sd 141.42, t(1) = 12.706, half-width 1270.6.
        assert!(
            (n.difference.high - (200.0 + 12.706 * 100.0)).abs() < 0.1,
            "{n:?}"
        );
        let table = markdown(&comparisons);
        assert!(
            table.contains("| dropout | 10 | 2 | 1100 [")
                && table.contains("| +200 [-1071, +1471] |"),
            "{table}"
        );
        let (_, comparisons) = compare(&results[2..], &baseline);
        assert!(comparisons[0].samples.is_none());
        assert!(!markdown(&comparisons).contains("on-policy samples"));
    }
}
