//! The rough, sloped ground of the paper: piecewise-linear segments 0.5–1.0 m long
//! with slopes in {−10°, −5°, 0°, +5°, +10°}, generated from a seed.
//!
//! A terrain starts with a flat run-up: the ground is level from [`Terrain::START_X`]
//! to `run_up` metres past the walker's start (x = 0), so every trial begins on flat
//! ground in the demonstrator's steady gait; the random segments follow. The fixed
//! training and test terrains are committed as JSON files under
//! `experiments/terrains/`, so they never change even if this generator does.
//!
//! # The fixed terrains
//!
//! The ground runs from x = −2 m, flat up to 1.5 m past the start, then in random
//! segments 0.5–1.0 m long (on a 1 cm grid) with slopes drawn from
//! {−10°, −5°, 0°, +5°, +10°}, to at least 16 m (a 700-step trial covers about 8.5 m).
//! Three fixed sets are committed as JSON under `experiments/terrains/` and never
//! regenerated (the `terrains` binary writes missing ones and checks the others against
//! their seeds):
//!
//! | set | names | seeds | use |
//! |---|---|---|---|
//! | training | `train-00` … `train-09` | 1000–1009 | the demonstrations GPS learns from (the first 1, 5 or 10) |
//! | validation | `val-00` … `val-09` | 3000–3009 | every setting is chosen here |
//! | test | `test-00` … `test-09` | 2000–2009 | reported only |
//!
//! `--terrain PATH` reads any file of that format, `--terrain-seed N` generates one.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, bail, ensure};
use rand::{RngExt, SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};

/// The slopes a segment may have, in degrees (the paper's 5° increments).
pub const SLOPES_DEG: [f64; 5] = [-10.0, -5.0, 0.0, 5.0, 10.0];
/// Shortest and longest segment, in metres (the paper's 0.5–1.0 m).
pub const SEGMENT_LENGTH: (f64, f64) = (0.5, 1.0);

/// One straight piece of ground: its horizontal extent and its slope.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    /// Horizontal length in metres.
    pub length: f64,
    /// Slope in degrees, positive uphill in the walking direction (+x).
    pub slope_deg: f64,
}

/// How a terrain is generated: what a seed turns into.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TerrainSpec {
    /// Flat ground ahead of the start, in metres.
    pub run_up: f64,
    /// The rough part must reach at least this far (start at x = 0), in metres.
    pub length: f64,
}

impl Default for TerrainSpec {
    /// A 700-step trial at 1.2 m/s covers 8.4 m; 16 m leaves a wide margin.
    fn default() -> Self {
        Self {
            run_up: 1.5,
            length: 16.0,
        }
    }
}

/// A piecewise-linear ground profile, as stored in `experiments/terrains/*.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Terrain {
    pub name: String,
    /// The seed it was generated from, kept for the record.
    pub seed: u64,
    /// Flat ground from x = 0 to x = `run_up`, in metres.
    pub run_up: f64,
    pub segments: Vec<Segment>,
    /// Vertices `(x, y)` of the ground line, derived from the fields above.
    #[serde(skip)]
    vertices: Vec<[f64; 2]>,
}

impl Terrain {
    /// Where the ground begins, behind the walker's start.
    pub const START_X: f64 = -2.0;

    /// Generates a terrain from a seed. The same seed always gives the same terrain.
    pub fn generate(name: impl Into<String>, seed: u64, spec: TerrainSpec) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut segments = Vec::new();
        let mut x = spec.run_up;
        while x < spec.length {
            // Lengths on a 1 cm grid keep the files readable.
            let length =
                (rng.random_range(SEGMENT_LENGTH.0..=SEGMENT_LENGTH.1) * 100.0).round() / 100.0;
            let slope_deg = SLOPES_DEG[rng.random_range(0..SLOPES_DEG.len())];
            segments.push(Segment { length, slope_deg });
            x += length;
        }
        Self::from_parts(name.into(), seed, spec.run_up, segments)
            .expect("generated terrain is valid")
    }

    /// Builds a terrain from its stored fields, checking the paper's rules.
    pub fn from_parts(
        name: String,
        seed: u64,
        run_up: f64,
        segments: Vec<Segment>,
    ) -> Result<Self> {
        let mut terrain = Self {
            name,
            seed,
            run_up,
            segments,
            vertices: Vec::new(),
        };
        terrain.validate()?;
        terrain.vertices = terrain.compute_vertices();
        Ok(terrain)
    }

    fn validate(&self) -> Result<()> {
        ensure!(
            self.run_up.is_finite() && (0.0..=10.0).contains(&self.run_up),
            "terrain '{}': run_up must be between 0 and 10 m, got {}",
            self.name,
            self.run_up
        );
        ensure!(
            !self.segments.is_empty(),
            "terrain '{}': no segments",
            self.name
        );
        for (i, s) in self.segments.iter().enumerate() {
            ensure!(
                s.length.is_finite()
                    && s.length >= SEGMENT_LENGTH.0 - 1e-9
                    && s.length <= SEGMENT_LENGTH.1 + 1e-9,
                "terrain '{}': segment {i} is {} m long; segments must be {}–{} m",
                self.name,
                s.length,
                SEGMENT_LENGTH.0,
                SEGMENT_LENGTH.1
            );
            ensure!(
                SLOPES_DEG.contains(&s.slope_deg),
                "terrain '{}': segment {i} has slope {}°; slopes must be one of {:?}",
                self.name,
                s.slope_deg,
                SLOPES_DEG
            );
        }
        Ok(())
    }

    fn compute_vertices(&self) -> Vec<[f64; 2]> {
        let mut v = vec![[Self::START_X, 0.0], [self.run_up, 0.0]];
        let (mut x, mut y) = (self.run_up, 0.0);
        for s in &self.segments {
            x += s.length;
            y += s.length * s.slope_deg.to_radians().tan();
            v.push([x, y]);
        }
        v
    }

    /// Reads a terrain file (JSON), with a message that names the file on any error.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read terrain file {}", path.display()))?;
        Self::from_json(&text).with_context(|| format!("terrain file {}", path.display()))
    }

    /// A terrain from its JSON text (what [`Terrain::save`] writes), checked against the
    /// terrain rules.
    pub fn from_json(text: &str) -> Result<Self> {
        let raw: Terrain = serde_json::from_str(text).context("not a valid terrain")?;
        Self::from_parts(raw.name, raw.seed, raw.run_up, raw.segments)
            .context("breaks the terrain rules")
    }

    /// Writes the terrain as pretty JSON (write to a temporary file, then rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)? + "\n";
        crate::io::write_atomic(path, text.as_bytes())
    }

    /// The ground line's vertices, from [`Self::START_X`] to the far end.
    pub fn vertices(&self) -> &[[f64; 2]] {
        &self.vertices
    }

    /// Where the ground ends, in metres.
    pub fn end_x(&self) -> f64 {
        self.vertices.last().map_or(0.0, |v| v[0])
    }

    /// Index of the segment of `vertices` under x (clamped to the ends).
    fn piece(&self, x: f64) -> usize {
        let v = &self.vertices;
        let i = v.partition_point(|p| p[0] <= x);
        i.clamp(1, v.len() - 1) - 1
    }

    /// Ground height at horizontal position x (the line extends flat past both ends).
    pub fn height(&self, x: f64) -> f64 {
        let v = &self.vertices;
        if x <= v[0][0] {
            return v[0][1];
        }
        if x >= v[v.len() - 1][0] {
            return v[v.len() - 1][1];
        }
        let i = self.piece(x);
        let ([x0, y0], [x1, y1]) = (v[i], v[i + 1]);
        y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    }

    /// Ground slope (dy/dx) at horizontal position x.
    pub fn slope(&self, x: f64) -> f64 {
        let v = &self.vertices;
        if x <= v[0][0] || x >= v[v.len() - 1][0] {
            return 0.0;
        }
        let i = self.piece(x);
        (v[i + 1][1] - v[i][1]) / (v[i + 1][0] - v[i][0])
    }
}

/// Which fixed terrains a command runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TerrainSet {
    Train,
    /// Held out from training like the test set, but for choosing settings: every choice
    /// made by looking at results is made on the training or validation terrains, and
    /// the test terrains only report.
    Val,
    Test,
    All,
}

/// The number of fixed terrains in each of the training, validation and test sets.
pub const SET_SIZE: usize = 10;

/// The directory of the committed terrains, `terrains/` in the data directory
/// (`experiments/terrains/`).
pub fn terrain_dir() -> Result<std::path::PathBuf> {
    crate::data::path("terrains")
}

/// The names of the fixed terrains of a set: `train-00` … `train-09`, `val-00` …
/// `val-09`, `test-00` … `test-09`.
pub fn set_names(set: TerrainSet) -> Vec<String> {
    fn names(prefix: &'static str) -> impl Iterator<Item = String> {
        (0..SET_SIZE).map(move |i| format!("{prefix}-{i:02}"))
    }
    match set {
        TerrainSet::Train => names("train").collect(),
        TerrainSet::Val => names("val").collect(),
        TerrainSet::Test => names("test").collect(),
        TerrainSet::All => names("train")
            .chain(names("val"))
            .chain(names("test"))
            .collect(),
    }
}

/// The seed each fixed terrain was generated from (what `terrains` writes).
pub fn fixed_seed(name: &str) -> Result<u64> {
    let (prefix, index) = name
        .rsplit_once('-')
        .with_context(|| format!("unknown terrain name '{name}'"))?;
    let index: u64 = index
        .parse()
        .with_context(|| format!("unknown terrain name '{name}'"))?;
    let base = match prefix {
        "train" => 1000,
        "test" => 2000,
        "val" => 3000,
        _ => bail!("unknown terrain name '{name}'"),
    };
    ensure!((index as usize) < SET_SIZE, "unknown terrain name '{name}'");
    Ok(base + index)
}

/// Resolves what a user typed after `--terrain`: a fixed terrain's name (`train-03`)
/// or the path of a terrain file.
pub fn resolve(name_or_path: &str) -> Result<Terrain> {
    let path = Path::new(name_or_path);
    if path.extension().is_some_and(|e| e == "json") || path.components().count() > 1 {
        return Terrain::load(path);
    }
    let file = terrain_dir()?.join(format!("{name_or_path}.json"));
    if !file.exists() {
        bail!(
            "unknown terrain '{name_or_path}': not a file, and not one of the fixed terrains \
             train-00..train-09, val-00..val-09, test-00..test-09"
        );
    }
    Terrain::load(&file)
}

/// Loads the fixed terrains of a set from `experiments/terrains/`.
pub fn load_set(set: TerrainSet) -> Result<Vec<Terrain>> {
    set_names(set).iter().map(|n| resolve(n)).collect()
}

/// The terrains a command runs on: the named ones (fixed names or files) and the ones
/// generated from seeds, or, when neither is given, a fixed set.
pub fn select(names: &[String], seeds: &[u64], set: TerrainSet) -> Result<Vec<Arc<Terrain>>> {
    let mut terrains: Vec<Terrain> = names.iter().map(|t| resolve(t)).collect::<Result<_>>()?;
    terrains.extend(
        seeds
            .iter()
            .map(|&s| Terrain::generate(format!("seed-{s}"), s, TerrainSpec::default())),
    );
    if terrains.is_empty() {
        terrains = load_set(set)?;
    }
    Ok(terrains.into_iter().map(Arc::new).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_terrains_obey_segment_and_slope_rules() {
        for seed in 0..50 {
            let t = Terrain::generate("t", seed, TerrainSpec::default());
            assert!(t.end_x() >= TerrainSpec::default().length);
            for w in t.vertices()[1..].windows(2) {
                let dx = w[1][0] - w[0][0];
                assert!(
                    (0.5 - 1e-9..=1.0 + 1e-9).contains(&dx),
                    "segment length {dx}"
                );
                let slope = ((w[1][1] - w[0][1]) / dx).atan().to_degrees();
                let nearest = SLOPES_DEG
                    .iter()
                    .map(|s| (s - slope).abs())
                    .fold(f64::INFINITY, f64::min);
                assert!(nearest < 1e-9, "slope {slope}");
            }
        }
    }

    #[test]
    fn same_seed_same_terrain_and_different_seeds_differ() {
        let a = Terrain::generate("a", 7, TerrainSpec::default());
        let b = Terrain::generate("a", 7, TerrainSpec::default());
        let c = Terrain::generate("a", 8, TerrainSpec::default());
        assert_eq!(a, b);
        assert_eq!(a.vertices(), b.vertices());
        assert_ne!(a.segments, c.segments);
    }

    #[test]
    fn height_interpolates_and_is_flat_over_the_run_up() {
        let t = Terrain::generate("t", 3, TerrainSpec::default());
        assert_eq!(t.height(-1.0), 0.0);
        assert_eq!(t.height(t.run_up), 0.0);
        let v = t.vertices();
        for w in v.windows(2) {
            let mid = 0.5 * (w[0][0] + w[1][0]);
            assert!((t.height(mid) - 0.5 * (w[0][1] + w[1][1])).abs() < 1e-12);
            assert!((t.height(w[0][0]) - w[0][1]).abs() < 1e-12);
        }
    }

    #[test]
    fn json_round_trip_and_rule_violations_are_rejected() {
        let t = Terrain::generate("rt", 11, TerrainSpec::default());
        let dir = std::env::temp_dir().join(format!("terrain-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("rt.json");
        t.save(&path).unwrap();
        assert_eq!(Terrain::load(&path).unwrap(), t);

        let bad = serde_json::json!({"name": "x", "seed": 0, "run_up": 1.0,
            "segments": [{"length": 0.3, "slope_deg": 0.0}]});
        std::fs::write(&path, bad.to_string()).unwrap();
        let err = format!("{:#}", Terrain::load(&path).unwrap_err());
        assert!(err.contains("0.3 m long"), "{err}");

        let bad = serde_json::json!({"name": "x", "seed": 0, "run_up": 1.0,
            "segments": [{"length": 0.6, "slope_deg": 7.0}]});
        std::fs::write(&path, bad.to_string()).unwrap();
        assert!(format!("{:#}", Terrain::load(&path).unwrap_err()).contains("slope 7"));

        std::fs::write(&path, "{not json").unwrap();
        assert!(format!("{:#}", Terrain::load(&path).unwrap_err()).contains("not a valid terrain"));
        assert!(resolve("no-such-terrain").is_err());
        std::fs::remove_dir_all(&dir).ok();
    }
}
