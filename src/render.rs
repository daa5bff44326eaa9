//! Pictures of rollouts in the style of the paper's Figure 1: each terrain as a strip,
//! the walker drawn as a stick figure every so often, the trunk's path in red, and a
//! red cross where a trial failed. PNG or SVG, chosen by the file extension; `.gif` is
//! an animation of one trial ([`animate`]), the camera following the walker.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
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

/// Checks that `path` names a picture format the commands can write (`.png`, `.svg`,
/// or `.gif` for an animation) in a directory that exists, before any work.
pub fn check_path(path: &Path) -> Result<()> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("png" | "svg" | "gif") => {}
        _ => bail!(
            "cannot render to {}: use a .png, .svg or .gif file name",
            path.display()
        ),
    }
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !dir.is_dir() {
        bail!(
            "cannot render to {}: the directory {} does not exist",
            path.display(),
            dir.display()
        );
    }
    let probe = dir.join(format!(".render-probe-{}", std::process::id()));
    std::fs::write(&probe, b"").map_err(|e| anyhow!("cannot render to {}: {e}", path.display()))?;
    std::fs::remove_file(&probe).ok();
    Ok(())
}

/// Makes DejaVu Sans (embedded) plotters' "sans-serif", once, for captions and axes.
pub fn register_fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
            .map_err(|_| ())
            .expect("the embedded DejaVu Sans is a valid font");
    });
}

/// Draws each terrain with its rollouts (any number per terrain, matched by name)
/// to `path` (`.png` or `.svg`).
pub fn render(path: &Path, terrains: &[&Terrain], trajectories: &[&Trajectory]) -> Result<()> {
    check_path(path)?;
    if path.extension().is_some_and(|e| e == "gif") {
        bail!(
            "{}: an animation shows one trial; use animate",
            path.display()
        );
    }
    let layout = Layout::of(terrains, 1.0)?;
    write_picture(
        path,
        layout.size,
        |root| draw(root, terrains, trajectories, &layout),
        |root| draw(root, terrains, trajectories, &layout),
    )
}

/// Writes a still picture to `path`, `.png` or `.svg` by its name: drawn in memory by
/// `png` or `svg` (the same drawing on either backend), then written atomically by
/// [`crate::io::write_atomic`], so that a kill or a full disk never leaves half a
/// picture and an error names the file and the OS's reason. Every still picture the
/// crate writes (renders, learning curves, the grid's charts) goes through here.
pub fn write_picture(
    path: &Path,
    size: (u32, u32),
    png: impl FnOnce(DrawingArea<BitMapBackend<'_>, Shift>) -> Result<()>,
    svg: impl FnOnce(DrawingArea<SVGBackend<'_>, Shift>) -> Result<()>,
) -> Result<()> {
    let bytes = match path.extension().and_then(|e| e.to_str()) {
        Some("png") => {
            let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
            png(BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area())?;
            encode_png(&rgb, size.0, size.1)
                .with_context(|| format!("cannot encode {} as PNG", path.display()))?
        }
        Some("svg") => {
            let mut text = String::new();
            svg(SVGBackend::with_string(&mut text, size).into_drawing_area())?;
            text.into_bytes()
        }
        _ => bail!(
            "cannot draw to {}: use a .png or .svg file name",
            path.display()
        ),
    };
    crate::io::write_atomic(path, &bytes)
}

/// 8-bit RGB pixels, row by row, as a PNG file's bytes.
pub fn encode_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder
        .write_header()
        .and_then(|mut w| w.write_image_data(rgb))?;
    Ok(bytes)
}

/// The still picture's geometry: one strip per terrain over x ∈ `x`, every strip
/// spanning the same height so the scale is the same in x and y.
struct Layout {
    x: (f64, f64),
    /// The lowest and highest ground of each terrain in view.
    spans: Vec<(f64, f64)>,
    span: f64,
    size: (u32, u32),
}

impl Layout {
    /// At `zoom` times the files' scale.
    fn of(terrains: &[&Terrain], zoom: f64) -> Result<Self> {
        if terrains.is_empty() {
            bail!("nothing to render");
        }
        let (x0, x1) = (-1.0, 10.0);
        let spans: Vec<(f64, f64)> = terrains
            .iter()
            .map(|t| {
                t.vertices()
                    .iter()
                    .filter(|v| v[0] >= x0 && v[0] <= x1)
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                        (lo.min(v[1]), hi.max(v[1]))
                    })
            })
            .collect();
        let span = spans.iter().map(|(lo, hi)| hi - lo).fold(0.0, f64::max) + 2.0;
        let width = ((x1 - x0) * SCALE * zoom) as u32;
        let strip = (span * SCALE * zoom) as u32;
        Ok(Self {
            x: (x0, x1),
            spans,
            span,
            size: (width, strip * terrains.len() as u32),
        })
    }
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    terrains: &[&Terrain],
    trajectories: &[&Trajectory],
    layout: &Layout,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let (spans, span, (x0, x1)) = (&layout.spans, layout.span, layout.x);
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let strips = root.split_evenly((terrains.len(), 1));
    for ((terrain, strip), (lo, _)) in terrains.iter().zip(&strips).zip(spans) {
        let y0 = lo - 0.3;
        let mut chart = ChartBuilder::on(strip)
            .build_cartesian_2d(x0..x1, y0..y0 + span)
            .map_err(err)?;
        let (fill, edge) = ground(terrain, y0);
        chart.draw_series(std::iter::once(fill)).map_err(err)?;
        chart.draw_series(std::iter::once(edge)).map_err(err)?;
        for traj in trajectories.iter().filter(|t| t.terrain == terrain.name) {
            for (k, s) in traj.states.iter().enumerate() {
                if k % FIGURE_EVERY == 0 {
                    chart
                        .draw_series(stick_figure(&Skeleton::new(&s[..NQ]), 1))
                        .map_err(err)?;
                }
            }
            let path: Vec<(f64, f64)> = traj.states.iter().map(trunk_top).collect();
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

/// A point of a chart, in metres.
type Point = (f64, f64);

/// The ground: filled down to `bottom`, and its edge.
fn ground(terrain: &Terrain, bottom: f64) -> (Polygon<Point>, PathElement<Point>) {
    let line: Vec<(f64, f64)> = terrain.vertices().iter().map(|v| (v[0], v[1])).collect();
    let outline = line
        .iter()
        .copied()
        .chain([
            (terrain.end_x(), bottom),
            (terrain.vertices()[0][0], bottom),
        ])
        .collect::<Vec<_>>();
    (
        Polygon::new(outline, GROUND.filled()),
        PathElement::new(line, GROUND_EDGE.stroke_width(2)),
    )
}

/// The top of the trunk, whose path the pictures draw.
fn trunk_top(state: &crate::biped::State) -> (f64, f64) {
    let p = Skeleton::new(&state[..NQ]).links[0].apply([0.0, 0.5 * TRUNK_LENGTH]);
    (p[0], p[1])
}

/// The walker as lines, `width` pixels for the legs (twice that for the trunk).
fn stick_figure(sk: &Skeleton, width: u32) -> Vec<PathElement<(f64, f64)>> {
    let pt = |p: [f64; 2]| (p[0], p[1]);
    let mut lines = vec![PathElement::new(
        vec![pt(sk.hip), pt(sk.head)],
        TRUNK.stroke_width(2 * width),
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
            color.stroke_width(width),
        ));
    }
    lines
}

/// RGB pixels, row-major, 3 bytes a pixel.
pub struct Rgb {
    pub pixels: Vec<u8>,
    pub width: u32,
    pub height: u32,
}

/// The still picture of [`render`] as RGB pixels, for TensorBoard's images.
pub fn render_rgb(terrains: &[&Terrain], trajectories: &[&Trajectory]) -> Result<Rgb> {
    // Half the scale of the files: TensorBoard shows it at a glance.
    let layout = Layout::of(terrains, 0.5)?;
    let (width, height) = layout.size;
    let mut buffer = vec![0u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (width, height)).into_drawing_area();
        draw(root, terrains, trajectories, &layout)?;
    }
    Ok(Rgb {
        pixels: buffer,
        width,
        height,
    })
}

/// How an animation plays.
#[derive(Debug, Clone, Copy)]
pub struct Animation {
    /// Playback speed: 1 is real time, 2 twice as fast.
    pub speed: f64,
}

impl Default for Animation {
    fn default() -> Self {
        Self { speed: 1.0 }
    }
}

/// Frames per second of playback.
const FPS: f64 = 20.0;
/// The animation's size in pixels, and its scale.
const FRAME: (u32, u32) = (480, 300);
const FRAME_SCALE: f64 = 120.0;

impl Animation {
    /// Control steps between frames (at least one) for `dt` s per step.
    fn stride(&self, dt: f64) -> usize {
        ((self.speed / (FPS * dt)).round() as usize).max(1)
    }
}

/// Writes an animated GIF of one trial on `terrain` to `path`: the camera follows the
/// trunk, the trunk's path so far in red, each foot in contact marked with a dot, and a
/// caption with the terrain, the time and the speed, ending on the outcome. Written to
/// a temporary file and renamed. Returns the number of frames.
pub fn animate(
    path: &Path,
    terrain: &Terrain,
    trial: &Trajectory,
    animation: Animation,
) -> Result<usize> {
    check_path(path)?;
    if path.extension().is_none_or(|e| e != "gif") {
        bail!("{}: an animation is a .gif file", path.display());
    }
    if !(animation.speed.is_finite() && animation.speed > 0.0) {
        bail!(
            "the playback speed must be positive, got {}",
            animation.speed
        );
    }
    if trial.states.is_empty() {
        bail!("nothing to animate: the trial has no states");
    }
    register_fonts();
    let dt = trial.control_dt;
    let stride = animation.stride(dt);
    let delay_ms = (1000.0 / FPS).round() as u32;
    let tmp = path.with_file_name(format!(
        ".{}.tmp-{}.gif",
        path.file_name().unwrap_or_default().to_string_lossy(),
        std::process::id()
    ));
    let frames: Vec<usize> = (0..trial.states.len())
        .step_by(stride)
        .chain(std::iter::once(trial.states.len() - 1))
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let result = (|| -> Result<()> {
        let root = BitMapBackend::gif(&tmp, FRAME, delay_ms)
            .map_err(|e| anyhow!("cannot write {}: {e:?}", tmp.display()))?
            .into_drawing_area();
        for (i, &t) in frames.iter().enumerate() {
            let last = i + 1 == frames.len();
            draw_frame(&root, terrain, trial, t, last)?;
        }
        Ok(())
    })();
    if let Err(e) = result {
        std::fs::remove_file(&tmp).ok();
        return Err(e);
    }
    std::fs::rename(&tmp, path)
        .map_err(|e| anyhow!("cannot move {} to {}: {e}", tmp.display(), path.display()))?;
    Ok(frames.len())
}

/// One frame of [`animate`] as RGB pixels (480 × 300): the walker at state `t` of a
/// trial, recorded so far or whole (the Python environment's `rgb_array`).
pub fn frame_rgb(terrain: &Terrain, trial: &Trajectory, t: usize) -> Result<Rgb> {
    if t >= trial.states.len() {
        bail!("no state {t} in a trial of {} states", trial.states.len());
    }
    register_fonts();
    let (width, height) = FRAME;
    let mut buffer = vec![0u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, FRAME).into_drawing_area();
        draw_frame(&root, terrain, trial, t, false)?;
        root.present()
            .map_err(|e| anyhow!("drawing failed: {e:?}"))?;
    }
    Ok(Rgb {
        pixels: buffer,
        width,
        height,
    })
}

/// One frame of [`animate`]: the walker at state `t` of the trial.
fn draw_frame<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    terrain: &Terrain,
    trial: &Trajectory,
    t: usize,
    last: bool,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let s = &trial.states[t];
    let (w, h) = (FRAME.0 as f64 / FRAME_SCALE, FRAME.1 as f64 / FRAME_SCALE);
    let cx = s[crate::biped::X];
    // The ground a quarter up the frame, the walker above it.
    let cy = terrain.height(cx) + 0.3 * h;
    let (x0, x1, y0, y1) = (cx - 0.45 * w, cx + 0.55 * w, cy - 0.5 * h, cy + 0.5 * h);
    let mut chart = ChartBuilder::on(root)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    let (fill, edge) = ground(terrain, y0 - 1.0);
    chart.draw_series(std::iter::once(fill)).map_err(err)?;
    chart.draw_series(std::iter::once(edge)).map_err(err)?;
    let trunk_path: Vec<(f64, f64)> = trial.states[..=t].iter().map(trunk_top).collect();
    chart
        .draw_series(std::iter::once(PathElement::new(
            trunk_path,
            RED.stroke_width(2),
        )))
        .map_err(err)?;
    let sk = Skeleton::new(&s[..NQ]);
    chart.draw_series(stick_figure(&sk, 3)).map_err(err)?;
    // Contacts as of the step that starts here (the last state has none recorded).
    if let Some(contact) = trial
        .foot_contacts
        .get(t.min(trial.foot_contacts.len().saturating_sub(1)))
    {
        for (leg, color) in [(0, LEFT), (1, RIGHT)] {
            if contact[leg] {
                let p = sk.sole[leg];
                chart
                    .draw_series(std::iter::once(Circle::new(
                        (p[0], p[1]),
                        5,
                        color.filled(),
                    )))
                    .map_err(err)?;
            }
        }
    }
    let time = t as f64 * trial.control_dt;
    let window = (0.5 / trial.control_dt).round() as usize;
    let back = t.saturating_sub(window);
    let speed = if t > back {
        (s[crate::biped::X] - trial.states[back][crate::biped::X])
            / ((t - back) as f64 * trial.control_dt)
    } else {
        0.0
    };
    let style = TextStyle::from(("sans-serif", 15).into_font()).color(&BLACK);
    root.draw_text(
        &format!("{}   t = {time:.2} s   {speed:.2} m/s", trial.terrain),
        &style,
        (8, 6),
    )
    .map_err(err)?;
    let failure = trial.outcome.failure.filter(|(_, step)| *step <= t);
    if let Some((reason, step)) = failure {
        let why = match reason {
            crate::task::Failure::BodyContact => "a body part touched the ground",
            crate::task::Failure::TrunkTilt => "trunk tilted",
            crate::task::Failure::HipTooLow => "hip too low",
            crate::task::Failure::NoProgress => "no progress",
        };
        let text = format!("failed: {why} at {:.2} s", step as f64 * trial.control_dt);
        root.draw_text(&text, &style.color(&RED), (8, 26))
            .map_err(err)?;
    } else if last && trial.outcome.success {
        let green = RGBColor(20, 130, 40);
        root.draw_text("success", &style.color(&green), (8, 26))
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}
