//! Learning curves as pictures, without TensorBoard: one or more runs' `metrics.jsonl`
//! drawn in eight panels — success on the training, validation and test terrains; the
//! estimated return of each candidate and of θ*; w_r, with each iteration's acceptance
//! marked; seconds per phase; the share of the new policy's importance weight on the
//! guiding samples, the earlier policies' samples and its own; the effective number of
//! samples; and those shares along the trajectory at the first and the last iteration.
//! A mirror-descent GPS run gets its own eight: success; its samples' walking and the
//! undone steps; the C-step's KL against ε, its η and predicted gain; the S-step's loss;
//! the terrains that stepped; seconds. Runs are overlaid, one colour each.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail, ensure};
use plotters::coord::Shift;
use plotters::prelude::*;

/// One run's logged steps: (step, tag → value), in order.
#[derive(Debug, Clone)]
pub struct RunMetrics {
    pub name: String,
    pub steps: Vec<(usize, BTreeMap<String, f64>)>,
}

impl RunMetrics {
    /// A mirror-descent GPS run's metrics (drawn in their own panels).
    pub fn is_mdgps(&self) -> bool {
        self.steps.iter().any(|s| s.1.contains_key("mdgps/epsilon"))
    }

    /// Reads `metrics.jsonl` from a run's log directory (or the file itself); a line that
    /// is not a JSON object with a `step` is an error naming the file and the line.
    pub fn load(path: &Path) -> Result<Self> {
        let file: PathBuf = if path.is_dir() {
            path.join("metrics.jsonl")
        } else {
            path.to_path_buf()
        };
        let text = std::fs::read_to_string(&file)
            .with_context(|| format!("cannot read {}", file.display()))?;
        let mut steps = Vec::new();
        for (n, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let bad = || format!("{} line {}: not a metrics record", file.display(), n + 1);
            let value: serde_json::Value = serde_json::from_str(line).with_context(bad)?;
            let object = value.as_object().with_context(bad)?;
            let step = object
                .get("step")
                .and_then(|s| s.as_u64())
                .with_context(bad)? as usize;
            let values = object
                .iter()
                .filter(|(k, _)| *k != "step")
                .filter_map(|(k, v)| v.as_f64().map(|x| (k.clone(), x)))
                .collect();
            steps.push((step, values));
        }
        ensure!(!steps.is_empty(), "{} holds no metrics", file.display());
        let name = file.parent().and_then(|d| d.file_name()).map_or_else(
            || file.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        Ok(Self { name, steps })
    }

    /// `(step, value)` of every step that logged `tag`.
    fn series(&self, tag: &str) -> Vec<(f64, f64)> {
        self.steps
            .iter()
            .filter_map(|(s, v)| v.get(tag).map(|x| (*s as f64, *x)))
            .collect()
    }
}

/// One panel of the picture.
struct Panel {
    title: &'static str,
    /// (tag in metrics.jsonl, label) of each series.
    series: &'static [(&'static str, &'static str)],
    log_scale: bool,
    /// A fraction: drawn from 0 to 1.
    fraction: bool,
}

/// Success on the three terrain sets, the first panel of both searches' pictures.
const SUCCESS: Panel = Panel {
    title: "success rate",
    series: &[
        ("eval/train_success", "train"),
        ("eval/val_success", "validation"),
        ("eval/test_success", "test"),
    ],
    log_scale: false,
    fraction: true,
};

const PANELS: [Panel; 6] = [
    SUCCESS,
    Panel {
        title: "estimated return per terrain",
        series: &[
            ("gps/estimated_return", "candidate"),
            ("gps/best_estimated_return", "θ* before"),
        ],
        log_scale: false,
        fraction: false,
    },
    Panel {
        title: "w_r (● accepted, × rejected)",
        series: &[("gps/wr", "w_r")],
        log_scale: true,
        fraction: false,
    },
    Panel {
        title: "seconds",
        series: &[
            ("time/optimize_seconds", "optimize Φ"),
            ("time/sample_seconds", "sample"),
            ("time/eval_seconds", "evaluate"),
        ],
        log_scale: false,
        fraction: false,
    },
    Panel {
        title: "the new policy's importance weight on",
        series: &[
            ("weights/guiding", "guiding samples"),
            ("weights/earlier", "earlier policies' samples"),
            ("weights/newest", "its own samples"),
        ],
        log_scale: false,
        fraction: true,
    },
    Panel {
        title: "effective samples per terrain",
        series: &[("gps/effective_samples", "1 / Σ w²")],
        log_scale: false,
        fraction: false,
    },
];

/// Mirror-descent GPS's panels (`gps.algorithm = "mdgps"`), in place of the eight above.
const MDGPS_PANELS: [Panel; 8] = [
    SUCCESS,
    Panel {
        title: "θ's own samples that walked; steps undone (1)",
        series: &[
            ("mdgps/on_policy_success", "walked"),
            ("mdgps/undone", "undone"),
        ],
        log_scale: false,
        fraction: true,
    },
    Panel {
        title: "C-step: mean KL per step and its bound ε",
        series: &[("mdgps/kl", "KL"), ("mdgps/epsilon", "ε")],
        log_scale: true,
        fraction: false,
    },
    Panel {
        title: "C-step: the dual's η",
        series: &[("mdgps/eta", "η")],
        log_scale: true,
        fraction: false,
    },
    Panel {
        title: "C-step: predicted gain in return per terrain",
        series: &[("mdgps/predicted_gain", "predicted")],
        log_scale: false,
        fraction: false,
    },
    Panel {
        title: "S-step: weighted regression loss",
        series: &[
            ("mdgps/s_step_initial_loss", "before"),
            ("mdgps/s_step_final_loss", "after"),
        ],
        log_scale: true,
        fraction: false,
    },
    Panel {
        title: "dynamics: one-step error on the samples that fell (1: no better than none)",
        series: &[("mdgps/dynamics_error", "error")],
        log_scale: false,
        fraction: false,
    },
    Panel {
        title: "seconds",
        series: &[
            ("time/iteration_seconds", "iteration"),
            ("time/eval_seconds", "evaluate"),
        ],
        log_scale: false,
        fraction: false,
    },
];

/// The picture's size in pixels.
pub const SIZE: (u32, u32) = (1200, 1600);

/// One line through `data` in `chart`, with its legend entry.
fn labelled_line<DB: DrawingBackend, CT: plotters::coord::CoordTranslate<From = (f64, f64)>>(
    chart: &mut ChartContext<'_, DB, CT>,
    data: &[(f64, f64)],
    color: RGBAColor,
    width: u32,
    label: String,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .draw_series(LineSeries::new(data.to_vec(), color.stroke_width(width)))
        .map_err(|e| anyhow!("drawing failed: {e:?}"))?
        .label(label)
        .legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(width))
        });
    Ok(())
}

/// Draws the runs' curves to `path` (`.png` or `.svg`), written atomically.
pub fn plot(path: &Path, runs: &[RunMetrics]) -> Result<()> {
    ensure!(!runs.is_empty(), "no runs to plot");
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    if !matches!(ext, "png" | "svg") {
        bail!(
            "cannot plot to {}: use a .png or .svg file name",
            path.display()
        );
    }
    crate::render::check_path(path)?;
    crate::render::register_fonts();
    crate::render::write_picture(path, SIZE, |root| draw(root, runs), |root| draw(root, runs))
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, runs: &[RunMetrics]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let last_step = runs
        .iter()
        .flat_map(|r| r.steps.iter().map(|s| s.0))
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    let ticks = (last_step as usize + 1).min(12);
    let areas = root.split_evenly((4, 2));
    if !runs.iter().any(RunMetrics::is_mdgps) {
        for (area, first) in areas[PANELS.len()..].iter().zip([true, false]) {
            weight_profile(area, runs, first)?;
        }
    }
    let mdgps = runs.iter().any(RunMetrics::is_mdgps);
    let panels: &[Panel] = if mdgps { &MDGPS_PANELS } else { &PANELS };
    for (area, panel) in areas.iter().zip(panels) {
        let Panel {
            title,
            series,
            log_scale: log,
            fraction,
        } = *panel;
        let points: Vec<Vec<Vec<(f64, f64)>>> = runs
            .iter()
            .map(|r| series.iter().map(|(tag, _)| r.series(tag)).collect())
            .collect();
        let ys: Vec<f64> = points.iter().flatten().flatten().map(|p| p.1).collect();
        let mut chart = ChartBuilder::on(area);
        chart
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(70);
        let x_range = 0.0..last_step;
        let (lo, hi) = ys
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| {
                (a.min(y), b.max(y))
            });
        if log {
            let (lo, hi) = if ys.iter().any(|y| *y > 0.0) {
                let positive = ys.iter().copied().filter(|y| *y > 0.0);
                (
                    positive.clone().fold(f64::INFINITY, f64::min) / 2.0,
                    hi * 2.0,
                )
            } else {
                (1e-6, 1.0)
            };
            let mut chart = chart
                .build_cartesian_2d(x_range, (lo..hi).log_scale())
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("GPS iteration")
                .x_labels(ticks)
                .x_label_formatter(&|x| format!("{x:.0}"))
                .draw()
                .map_err(err)?;
            for (r, run) in runs.iter().enumerate() {
                for (j, (tag, label)) in series.iter().enumerate() {
                    let color = Palette99::pick(if runs.len() == 1 { j } else { r }).to_rgba();
                    let data: Vec<(f64, f64)> =
                        run.series(tag).into_iter().filter(|p| p.1 > 0.0).collect();
                    if data.is_empty() {
                        continue;
                    }
                    let width = 2 + u32::from(j == 0);
                    labelled_line(
                        &mut chart,
                        &data,
                        color,
                        width,
                        format!("{}: {label}", run.name),
                    )?;
                    // Each importance-sampled iteration's acceptance, on w_r.
                    if *tag != "gps/wr" {
                        continue;
                    }
                    for (s, a) in run.series("gps/accepted") {
                        let Some(&(_, w)) = data.iter().find(|p| p.0 == s) else {
                            continue;
                        };
                        if a > 0.5 {
                            chart
                                .draw_series(std::iter::once(Circle::new(
                                    (s, w),
                                    5,
                                    color.filled(),
                                )))
                                .map_err(err)?;
                        } else {
                            chart
                                .draw_series(std::iter::once(Cross::new(
                                    (s, w),
                                    5,
                                    color.stroke_width(2),
                                )))
                                .map_err(err)?;
                        }
                    }
                }
            }
            legend(&mut chart)?;
            continue;
        }
        let (lo, hi) = if fraction {
            (0.0, 1.05)
        } else if lo.is_finite() && hi > lo {
            let pad = 0.05 * (hi - lo);
            (lo - pad, hi + pad)
        } else if lo.is_finite() {
            (lo - 1.0, lo + 1.0)
        } else {
            (0.0, 1.0)
        };
        let mut chart = chart.build_cartesian_2d(x_range, lo..hi).map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("GPS iteration")
            .x_labels(ticks)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .draw()
            .map_err(err)?;
        for (r, run) in runs.iter().enumerate() {
            for (j, (_, label)) in series.iter().enumerate() {
                // One run: a colour per series; several: a colour per run, the series
                // told apart by their marks.
                let color = Palette99::pick(if runs.len() == 1 { j } else { r }).to_rgba();
                let data = points[r][j].clone();
                if data.is_empty() {
                    continue;
                }
                // One colour per run; the series of a panel differ by their marks.
                let width = 3 - j as u32;
                labelled_line(
                    &mut chart,
                    &data,
                    color,
                    width,
                    format!("{}: {label}", run.name),
                )?;
                match j {
                    0 => chart.draw_series(data.iter().map(|p| Circle::new(*p, 4, color.filled()))),
                    1 => chart.draw_series(
                        data.iter()
                            .map(|p| TriangleMarker::new(*p, 5, color.filled())),
                    ),
                    _ => chart.draw_series(
                        data.iter()
                            .map(|p| Cross::new(*p, 4, color.stroke_width(2))),
                    ),
                }
                .map_err(err)?;
            }
        }
        legend(&mut chart)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Where the new policy's importance weight lies along the trajectory (its tenths), at
/// the first GPS iteration or the last one each run logged: the guiding samples', the
/// earlier policies' and its own share.
fn weight_profile<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    runs: &[RunMetrics],
    first: bool,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {e:?}");
    let title = if first {
        "weight along the trajectory, first iteration"
    } else {
        "weight along the trajectory, last iteration"
    };
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..1.0, 0.0..1.05)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("fraction of the trajectory")
        .draw()
        .map_err(err)?;
    const BINS: usize = 10;
    for (r, run) in runs.iter().enumerate() {
        let logged: Vec<&BTreeMap<String, f64>> = run
            .steps
            .iter()
            .filter(|(_, v)| v.contains_key("weights/newest_by_time/0"))
            .map(|(_, v)| v)
            .collect();
        let Some(values) = (if first { logged.first() } else { logged.last() }) else {
            continue;
        };
        for (j, (group, label)) in [
            ("guiding", "guiding"),
            ("earlier", "earlier policies'"),
            ("newest", "its own"),
        ]
        .into_iter()
        .enumerate()
        {
            let points: Vec<(f64, f64)> = (0..BINS)
                .filter_map(|b| {
                    let v = values.get(&format!("weights/{group}_by_time/{b}"))?;
                    Some(((b as f64 + 0.5) / BINS as f64, *v))
                })
                .collect();
            let color = Palette99::pick(if runs.len() == 1 { j } else { r }).to_rgba();
            let width = 3 - j as u32;
            chart
                .draw_series(LineSeries::new(points, color.stroke_width(width)))
                .map_err(err)?
                .label(format!("{}: {label}", run.name))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(width))
                });
        }
    }
    legend(&mut chart)
}

/// The series' labels, in a box.
fn legend<'a, DB, CT>(chart: &mut ChartContext<'a, DB, CT>) -> Result<()>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: plotters::coord::CoordTranslate,
{
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("drawing failed: {e:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_drawn_curve_is_the_logged_numbers() {
        // One run that logged only training success 0, 0.5, 1 at steps 0, 1, 2: its curve
        // in the SVG is three points, equally spaced in x, and in y each the same step
        // higher (a linear axis) — the numbers, not the picture of some other run.
        let dir = std::env::temp_dir().join(format!("plot-known-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("metrics.jsonl"),
            "{\"step\":0,\"eval/train_success\":0.0}\n{\"step\":1,\"eval/train_success\":0.5}\n{\"step\":2,\"eval/train_success\":1.0}\n",
        )
        .unwrap();
        let svg = dir.join("curves.svg");
        plot(&svg, &[RunMetrics::load(&dir).unwrap()]).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        let curves: Vec<Vec<(f64, f64)>> = text
            .split("<polyline")
            .skip(1)
            .filter_map(|p| {
                let points = p.split("points=\"").nth(1)?.split('"').next()?;
                Some(
                    points
                        .split_whitespace()
                        .map(|xy| {
                            let (x, y) = xy.split_once(',').unwrap();
                            (x.parse().unwrap(), y.parse().unwrap())
                        })
                        .collect(),
                )
            })
            .filter(|c: &Vec<(f64, f64)>| c.len() == 3)
            .collect();
        assert_eq!(curves.len(), 1, "{curves:?}");
        let c = &curves[0];
        let (dx, dy) = (c[1].0 - c[0].0, c[1].1 - c[0].1);
        assert!(dx > 0.0 && dy < 0.0, "{c:?}");
        assert!((c[2].0 - c[1].0 - dx).abs() <= 1.0, "{c:?}");
        assert!((c[2].1 - c[1].1 - dy).abs() <= 1.0, "{c:?}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_corrupt_line_is_named_by_its_number() {
        let dir = std::env::temp_dir().join(format!("plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("metrics.jsonl");
        std::fs::write(
            &file,
            "{\"step\":0,\"gps/wr\":1.0}\n{\"step\":1,\"gps/wr\":0.1}\n{\"step\": 2, oops\n",
        )
        .unwrap();
        let e = format!("{:#}", RunMetrics::load(&dir).unwrap_err());
        assert!(e.contains("line 3"), "{e}");
        std::fs::write(&file, "{\"step\":0,\"gps/wr\":1.0}\n[1, 2]\n").unwrap();
        let e = format!("{:#}", RunMetrics::load(&file).unwrap_err());
        assert!(e.contains("line 2"), "{e}");
        std::fs::write(
            &file,
            "{\"step\":0,\"gps/wr\":1.0}\n{\"step\":1,\"gps/wr\":0.1,\"gps/accepted\":1}\n",
        )
        .unwrap();
        let run = RunMetrics::load(&dir).unwrap();
        assert_eq!(run.series("gps/wr"), vec![(0.0, 1.0), (1.0, 0.1)]);
        assert_eq!(run.series("gps/accepted"), vec![(1.0, 1.0)]);
        std::fs::remove_dir_all(&dir).ok();
    }
}
