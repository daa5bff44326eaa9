//! Pictures of rollouts in the style of the paper's Figure 1: each terrain as a strip,
//! the walker drawn as a stick figure every so often, the trunk's path in red, and a
//! red cross where a trial failed. PNG or SVG, chosen by the file extension.

use std::path::Path;

use anyhow::{Result, anyhow, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::biped::{NQ, Skeleton, TRUNK_LENGTH};
use crate::rollout::Trajectory;
use crate::terrain::Terrain;

/// Pixels per metre.
const SCALE: f64 = 110.0;
/// A stick figure every this many control steps.
const FIGURE_EVERY: usize = 20;

const GROUND: RGBColor = RGBColor(200, 200, 200);
const GROUND_EDGE: RGBColor = RGBColor(90, 90, 90);
const LEFT: RGBColor = RGBColor(30, 70, 160);
const RIGHT: RGBColor = RGBColor(20, 130, 70);
const TRUNK: RGBColor = RGBColor(40, 40, 40);

/// Checks that `path` names a picture format [`render`] can write, before any work.
pub fn check_path(path: &Path) -> Result<()> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("png" | "svg") => Ok(()),
        _ => bail!(
            "cannot render to {}: use a .png or .svg file name",
            path.display()
        ),
    }
}

/// Draws each terrain with its rollouts (any number per terrain, matched by name)
/// to `path` (`.png` or `.svg`).
pub fn render(path: &Path, terrains: &[&Terrain], trajectories: &[&Trajectory]) -> Result<()> {
    check_path(path)?;
    if terrains.is_empty() {
        bail!("nothing to render");
    }
    let (x0, x1) = (-1.0, 10.0);
    // One vertical span for every strip keeps the scale the same in x and y.
    let spans: Vec<(f64, f64)> = terrains
        .iter()
        .map(|t| {
            let (lo, hi) = t
                .vertices()
                .iter()
                .filter(|v| v[0] >= x0 && v[0] <= x1)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                    (lo.min(v[1]), hi.max(v[1]))
                });
            (lo, hi)
        })
        .collect();
    let span = spans.iter().map(|(lo, hi)| hi - lo).fold(0.0, f64::max) + 2.0;
    let width = ((x1 - x0) * SCALE) as u32;
    let strip = (span * SCALE) as u32;
    let size = (width, strip * terrains.len() as u32);
    match path.extension().and_then(|e| e.to_str()) {
        Some("png") => draw(
            BitMapBackend::new(path, size).into_drawing_area(),
            terrains,
            trajectories,
            &spans,
            span,
            (x0, x1),
        ),
        Some("svg") => draw(
            SVGBackend::new(path, size).into_drawing_area(),
            terrains,
            trajectories,
            &spans,
            span,
            (x0, x1),
        ),
        _ => bail!(
            "cannot render to {}: use a .png or .svg file name",
            path.display()
        ),
    }
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    terrains: &[&Terrain],
    trajectories: &[&Trajectory],
    spans: &[(f64, f64)],
    span: f64,
    (x0, x1): (f64, f64),
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let strips = root.split_evenly((terrains.len(), 1));
    for ((terrain, strip), (lo, _)) in terrains.iter().zip(&strips).zip(spans) {
        let y0 = lo - 0.3;
        let mut chart = ChartBuilder::on(strip)
            .build_cartesian_2d(x0..x1, y0..y0 + span)
            .map_err(err)?;
        let ground: Vec<(f64, f64)> = terrain
            .vertices()
            .iter()
            .map(|v| (v[0], v[1]))
            .chain([(terrain.end_x(), y0), (terrain.vertices()[0][0], y0)])
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(ground, GROUND.filled())))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                terrain
                    .vertices()
                    .iter()
                    .map(|v| (v[0], v[1]))
                    .collect::<Vec<_>>(),
                GROUND_EDGE.stroke_width(2),
            )))
            .map_err(err)?;
        for traj in trajectories.iter().filter(|t| t.terrain == terrain.name) {
            for (k, s) in traj.states.iter().enumerate() {
                if k % FIGURE_EVERY == 0 {
                    chart
                        .draw_series(stick_figure(&Skeleton::new(&s[..NQ])))
                        .map_err(err)?;
                }
            }
            let path: Vec<(f64, f64)> = traj
                .states
                .iter()
                .map(|s| {
                    let sk = Skeleton::new(&s[..NQ]);
                    let p = sk.links[0].apply([0.0, 0.5 * TRUNK_LENGTH]);
                    (p[0], p[1])
                })
                .collect();
            chart
                .draw_series(std::iter::once(PathElement::new(path, RED.stroke_width(2))))
                .map_err(err)?;
            if let Some((_, step)) = traj.outcome.failure {
                let s = &traj.states[step.min(traj.states.len() - 1)];
                let p = (s[0], s[1]);
                chart
                    .draw_series(std::iter::once(Cross::new(p, 8, RED.stroke_width(3))))
                    .map_err(err)?;
            }
        }
    }
    root.present().map_err(err)?;
    Ok(())
}

fn stick_figure(sk: &Skeleton) -> Vec<PathElement<(f64, f64)>> {
    let pt = |p: [f64; 2]| (p[0], p[1]);
    let mut lines = vec![PathElement::new(
        vec![pt(sk.hip), pt(sk.head)],
        TRUNK.stroke_width(2),
    )];
    for (leg, color) in [(0, LEFT), (1, RIGHT)] {
        lines.push(PathElement::new(
            vec![
                pt(sk.hip),
                pt(sk.knee[leg]),
                pt(sk.ankle[leg]),
                pt(sk.heel[leg]),
                pt(sk.toe[leg]),
                pt(sk.ankle[leg]),
            ],
            color.stroke_width(1),
        ));
    }
    lines
}
