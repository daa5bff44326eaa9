//! The importance weights' diagnosis over a grid's cells (issue 28), read from each
//! recorded cell's `metrics.jsonl`: how few samples carry the estimate, how much of the
//! weight lies on the newest policy's own samples and on the guiding samples, and how
//! often GPS accepted a candidate whose own new samples walked less often than θ*'s own
//! (the estimate rose while the walking fell), beside what GPS added to θ⁰.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::{Context, Result};
use serde::Serialize;

use super::CellResult;
use super::interval::Interval;

/// One cell's iterations, summarized.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CellDiagnosis {
    pub id: String,
    /// GPS iterations logged (step 0, the initialization, is not one).
    pub iterations: usize,
    pub accepted: usize,
    /// Accepted candidates whose own samples walked less often than θ*'s own samples on
    /// the same terrains.
    pub accepted_walking_less: usize,
    /// Whether the cell logged its own samples' success (`gps/own_success` and
    /// `gps/best_own_success`). A cell that ran before they were logged is judged by
    /// each iteration's fresh samples (`gps/on_policy_success`): θ*'s is its fresh
    /// samples' of the iteration that accepted it, θ⁰'s is unknown (so an acceptance
    /// while θ* is θ⁰ is not judged), and θ*'s resampled batches are left out.
    pub own_success_logged: bool,
    /// The largest such fall in the fraction of own samples walking (0 if none).
    pub largest_fall: f64,
    /// At that fall, the candidate's own samples' mean return minus θ*'s own
    /// (`gps/own_return − gps/best_own_return`), where the cell logged both: above 0
    /// where the paper's return itself preferred the policy that walks less, so that no
    /// estimate, however many samples carried it, would have refused it.
    pub return_rise_at_largest_fall: Option<f64>,
    /// Means over the iterations: the effective samples per terrain, and the shares of
    /// the new policy's importance weight on its own samples, on earlier policies' and
    /// on the guiding samples.
    pub effective_samples: f64,
    pub newest_share: f64,
    pub earlier_share: f64,
    pub guiding_share: f64,
    /// θ* − θ⁰ in training, validation and test success (none without θ⁰'s record).
    pub gain: Option<[f64; 3]>,
}

impl CellDiagnosis {
    /// From the cell's result and its `metrics.jsonl`; a step logged twice (a resumed
    /// sitting) counts once, its last line.
    pub fn of(result: &CellResult, metrics: &str) -> Result<Self> {
        let mut steps: BTreeMap<u64, serde_json::Value> = BTreeMap::new();
        for (n, line) in metrics
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
        {
            let v: serde_json::Value = serde_json::from_str(line)
                .with_context(|| format!("{}: metrics line {} is not JSON", result.id, n + 1))?;
            let step = v["step"]
                .as_u64()
                .with_context(|| format!("{}: metrics line {} has no step", result.id, n + 1))?;
            steps.insert(step, v);
        }
        let iterations: Vec<&serde_json::Value> = steps
            .values()
            .filter(|v| v.get("gps/accepted").is_some())
            .collect();
        let num = |v: &serde_json::Value, key: &str| v.get(key).and_then(|x| x.as_f64());
        let mean = |key: &str| {
            let values: Vec<f64> = iterations.iter().filter_map(|v| num(v, key)).collect();
            if values.is_empty() {
                f64::NAN
            } else {
                values.iter().sum::<f64>() / values.len() as f64
            }
        };
        let logged = iterations
            .iter()
            .any(|v| v.get("gps/own_success").is_some());
        // (fall in the fraction walking, own return − θ*'s own return)
        let (mut accepted, mut falls) = (0, Vec::<(f64, Option<f64>)>::new());
        let mut best_fresh: Option<f64> = None;
        for v in &iterations {
            if num(v, "gps/accepted") != Some(1.0) {
                continue;
            }
            accepted += 1;
            let (own, best) = if logged {
                (num(v, "gps/own_success"), num(v, "gps/best_own_success"))
            } else {
                (num(v, "gps/on_policy_success"), best_fresh)
            };
            if let (Some(own), Some(best)) = (own, best)
                && best - own > 1e-9
            {
                let rise = num(v, "gps/own_return")
                    .zip(num(v, "gps/best_own_return"))
                    .filter(|_| logged)
                    .map(|(own, best)| own - best);
                falls.push((best - own, rise));
            }
            if !logged {
                best_fresh = own;
            }
        }
        Ok(Self {
            id: result.id.clone(),
            iterations: iterations.len(),
            accepted,
            accepted_walking_less: falls.len(),
            own_success_logged: logged,
            largest_fall: falls.iter().map(|f| f.0).fold(0.0, f64::max),
            return_rise_at_largest_fall: falls
                .iter()
                .max_by(|a, b| a.0.total_cmp(&b.0))
                .and_then(|f| f.1),
            effective_samples: mean("gps/effective_samples"),
            newest_share: mean("weights/newest"),
            earlier_share: mean("weights/earlier"),
            guiding_share: mean("weights/guiding"),
            gain: result.initial_success.as_ref().map(|s| {
                [
                    result.train_success - s.train,
                    result.val_success - s.val,
                    result.test_success - s.test,
                ]
            }),
        })
    }
}

/// Which cells a row of the summary takes.
type Chooser = fn(&CellDiagnosis) -> bool;

/// A fall in the fraction walking this large is beyond sampling noise: about twice the
/// standard error of the difference of two fractions near 0.8 over 100 samples each
/// (an iteration's on-policy samples on 10 terrains).
pub const LARGE_FALL: f64 = 0.10;

/// The cells' table and, over the cells with θ⁰'s record, GPS's gain over θ⁰ in the
/// cells that accepted a candidate walking [`LARGE_FALL`] or more less, in those whose
/// accepted candidates walked less only by less than that, and in the others.
pub fn markdown(cells: &[CellDiagnosis]) -> String {
    let mut s = String::from(
        "| cell | iterations | accepted | accepted walking less (largest fall) | there, its own return − θ\\*'s | effective samples per terrain | weight on own / earlier / guiding samples | θ\\* − θ⁰ (train / val / test) |\n|---|---|---|---|---|---|---|---|\n",
    );
    for c in cells {
        let gain = c.gain.map_or_else(
            || "–".to_string(),
            |g| format!("{:+.2} / {:+.2} / {:+.2}", g[0], g[1], g[2]),
        );
        let mut less = if c.accepted_walking_less == 0 {
            "0".to_string()
        } else {
            format!("{} ({:.2})", c.accepted_walking_less, c.largest_fall)
        };
        if !c.own_success_logged {
            less += "\\*";
        }
        let rise = c
            .return_rise_at_largest_fall
            .map_or_else(|| "–".to_string(), |r| format!("{r:+.0}"));
        let _ = writeln!(
            s,
            "| {} | {} | {} | {less} | {rise} | {:.1} | {:.3} / {:.3} / {:.5} | {gain} |",
            c.id,
            c.iterations,
            c.accepted,
            c.effective_samples,
            c.newest_share,
            c.earlier_share,
            c.guiding_share,
        );
    }
    if cells.iter().any(|c| !c.own_success_logged) {
        s += "\n\\* The cell ran before its own samples' success was logged: judged by each iteration's fresh samples; θ\\*'s is its fresh samples' of the iteration that accepted it, θ⁰'s is unknown (an acceptance while θ\\* is θ⁰ is not judged), and θ\\*'s resampled batches are left out.\n";
    }
    s += "\nGPS's gain over θ⁰ (mean and 95% interval over the cells):\n\n| cells | count | θ\\* − θ⁰ train | val | test |\n|---|---|---|---|---|\n";
    let groups: [(&str, Chooser); 3] = [
        ("that accepted a candidate walking 0.10 or more less", |c| {
            c.largest_fall >= LARGE_FALL - 1e-9
        }),
        ("whose candidates walked less by under 0.10", |c| {
            c.accepted_walking_less > 0 && c.largest_fall < LARGE_FALL - 1e-9
        }),
        ("that accepted no candidate walking less", |c| {
            c.accepted_walking_less == 0
        }),
    ];
    for (name, chosen) in groups {
        let gains: Vec<[f64; 3]> = cells
            .iter()
            .filter(|c| chosen(c))
            .filter_map(|c| c.gain)
            .collect();
        if gains.is_empty() {
            let _ = writeln!(s, "| {name} | 0 | – | – | – |");
            continue;
        }
        let at = |k: usize| {
            Interval::of(&gains.iter().map(|g| g[k]).collect::<Vec<_>>(), false).show(
                gains.len(),
                3,
                true,
            )
        };
        let _ = writeln!(
            s,
            "| {name} | {} | {} | {} | {} |",
            gains.len(),
            at(0),
            at(1),
            at(2)
        );
    }
    let large: Vec<f64> = cells
        .iter()
        .filter(|c| c.largest_fall >= LARGE_FALL - 1e-9)
        .filter_map(|c| c.return_rise_at_largest_fall)
        .collect();
    if !large.is_empty() {
        let _ = writeln!(
            s,
            "\nOf the {n} cells that accepted a candidate walking 0.10 or more less and logged both returns, {rose} accepted it with its own samples' return above θ\\*'s own (the candidate's own return − θ\\*'s runs over all {n} from {low:+.0} to {high:+.0}): there the paper's return itself ranked the policy that walks less higher.",
            n = large.len(),
            rose = large.iter().filter(|r| **r > 0.0).count(),
            low = large.iter().copied().fold(f64::INFINITY, f64::min),
            high = large.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::super::Success;
    use super::*;

    fn result(initial: Option<Success>) -> CellResult {
        serde_json::from_value(serde_json::json!({
            "id": "deep50-t10-s0", "config": "deep50", "architecture": "deep50-softplus",
            "recipe": "paper", "train_terrains": 10, "seed": 0,
            "train_success": 0.9, "val_success": 0.7, "test_success": 0.5, "test_speed": 1.0,
            "best_iteration": 2, "initial_estimate": -1.0, "final_estimate": -0.5,
            "seconds": 1.0, "peak_memory_bytes": 1, "threads": 1,
            "initial_success": initial,
        }))
        .unwrap()
    }

    // Step 0 (the initialization) is not an iteration; iteration 1 accepts a candidate
    // walking as often as θ*, iteration 2 (logged twice, by a resumed sitting: the last
    // line counts) one walking 0.3 less, iteration 3 rejects one walking 0.5 less.
    const METRICS: &str = r#"{"step":0,"gps/samples":800}
{"step":1,"gps/accepted":1.0,"gps/own_success":0.8,"gps/best_own_success":0.8,"gps/effective_samples":10.0,"weights/newest":0.9,"weights/earlier":0.1,"weights/guiding":0.0}
{"step":2,"gps/accepted":0.0,"gps/own_success":0.1,"gps/best_own_success":0.8,"gps/effective_samples":99.0,"weights/newest":0.0,"weights/earlier":0.0,"weights/guiding":1.0}
{"step":2,"gps/accepted":1.0,"gps/own_success":0.5,"gps/best_own_success":0.8,"gps/own_return":-900.0,"gps/best_own_return":-1000.0,"gps/effective_samples":14.0,"weights/newest":0.8,"weights/earlier":0.2,"weights/guiding":0.0}

{"step":3,"gps/accepted":0.0,"gps/own_success":0.0,"gps/best_own_success":0.5,"gps/effective_samples":12.0,"weights/newest":0.7,"weights/earlier":0.28,"weights/guiding":0.02}
"#;

    #[test]
    fn a_cells_diagnosis_counts_the_acceptances_whose_own_samples_walked_less() {
        let initial = Success {
            train: 0.8,
            val: 0.8,
            test: 0.8,
        };
        let d = CellDiagnosis::of(&result(Some(initial)), METRICS).unwrap();
        assert_eq!(
            (d.iterations, d.accepted, d.accepted_walking_less),
            (3, 2, 1)
        );
        assert!((d.largest_fall - 0.3).abs() < 1e-12);
        // There the candidate's own return was −900 against θ*'s −1000.
        assert_eq!(d.return_rise_at_largest_fall, Some(100.0));
        let md = markdown(std::slice::from_ref(&d));
        assert!(md.contains("| 1 (0.30) | +100 |"), "{md}");
        assert!(
            md.contains("Of the 1 cells that accepted a candidate walking 0.10 or more less and logged both returns, 1 accepted it"),
            "{md}"
        );
        assert!((d.effective_samples - 12.0).abs() < 1e-12);
        assert!((d.newest_share - 0.8).abs() < 1e-12);
        assert!((d.earlier_share - 0.58 / 3.0).abs() < 1e-12);
        assert!((d.guiding_share - 0.02 / 3.0).abs() < 1e-12);
        let g = d.gain.unwrap();
        for (got, want) in g.iter().zip([0.1, -0.1, -0.3]) {
            assert!((got - want).abs() < 1e-12, "{g:?}");
        }
        assert!(
            CellDiagnosis::of(&result(None), METRICS)
                .unwrap()
                .gain
                .is_none()
        );
        assert!(d.own_success_logged);
        assert!(CellDiagnosis::of(&result(None), "{\"step\":1,").is_err());
    }

    #[test]
    fn a_cell_without_its_own_samples_success_is_judged_by_its_fresh_samples() {
        // Iteration 1 accepts while θ* is θ⁰ (unknown: not judged); 2 accepts one
        // walking 0.2 less than iteration 1's; 3 rejects; 4 accepts one walking more.
        let metrics = r#"{"step":0}
{"step":1,"gps/accepted":1.0,"gps/on_policy_success":0.6}
{"step":2,"gps/accepted":1.0,"gps/on_policy_success":0.4}
{"step":3,"gps/accepted":0.0,"gps/on_policy_success":0.0}
{"step":4,"gps/accepted":1.0,"gps/on_policy_success":0.5}
"#;
        let d = CellDiagnosis::of(&result(None), metrics).unwrap();
        assert!(!d.own_success_logged);
        assert_eq!(
            (d.iterations, d.accepted, d.accepted_walking_less),
            (4, 3, 1)
        );
        assert!((d.largest_fall - 0.2).abs() < 1e-12);
        assert_eq!(d.return_rise_at_largest_fall, None);
        let md = markdown(&[d]);
        assert!(md.contains("| 1 (0.20)\\* | – |"), "{md}");
        assert!(!md.contains("logged both returns"), "{md}");
    }

    #[test]
    fn the_summary_splits_the_cells_by_whether_they_accepted_walking_less() {
        let cell = |less: usize, gain: f64| CellDiagnosis {
            id: format!("c{less}{gain}"),
            iterations: 10,
            accepted: 3,
            accepted_walking_less: less,
            own_success_logged: true,
            largest_fall: if less > 0 { 0.2 } else { 0.0 },
            return_rise_at_largest_fall: None,
            effective_samples: 10.0,
            newest_share: 0.9,
            earlier_share: 0.1,
            guiding_share: 0.0,
            gain: Some([gain; 3]),
        };
        let mut small = cell(1, 0.3);
        small.largest_fall = 0.05;
        let md = markdown(&[cell(1, -0.2), cell(2, -0.4), cell(0, 0.1), small.clone()]);
        // Mean −0.3 over two cells (sd 0.141, t 12.706: ±1.271); one cell of each other.
        assert!(
            md.contains(
                "| that accepted a candidate walking 0.10 or more less | 2 | -0.300 [-1.571, +0.971] |"
            ),
            "{md}"
        );
        assert!(
            md.contains(
                "| whose candidates walked less by under 0.10 | 1 | +0.300 | +0.300 | +0.300 |"
            ),
            "{md}"
        );
        assert!(
            md.contains(
                "| that accepted no candidate walking less | 1 | +0.100 | +0.100 | +0.100 |"
            ),
            "{md}"
        );
        assert!(md.contains("| c2-0.4 | 10 | 3 |"), "{md}");
        assert!(md.contains("| 2 (0.20) |"), "{md}");
        assert!(!md.contains("logged both returns"), "{md}");
        // Returns logged: of the two large falls one rose (+500) and one fell (−40); the
        // small fall's +9000 stays out.
        let (mut rose, mut fell, mut small) = (cell(1, -0.2), cell(2, -0.4), small);
        rose.return_rise_at_largest_fall = Some(500.0);
        fell.return_rise_at_largest_fall = Some(-40.0);
        small.return_rise_at_largest_fall = Some(9000.0);
        let md = markdown(&[rose, fell, small]);
        assert!(
            md.contains("Of the 2 cells that accepted a candidate walking 0.10 or more less and logged both returns, 1 accepted it with its own samples' return above θ\\*'s own (the candidate's own return − θ\\*'s runs over all 2 from -40 to +500)"),
            "{md}"
        );
    }
}
