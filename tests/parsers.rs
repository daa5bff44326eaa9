//! Parsers never panic: every kind of file the project reads, mutated at random —
//! truncated, bytes flipped, lines dropped or repeated, numbers made extreme, NaN or
//! infinite, values of the wrong type — either parses or gives an error.
//!
//! A fixed number of cases per file kind (256) runs in `cargo test`; more is one command:
//! `PROPTEST_CASES=5000 cargo test --release --test parsers`.

use std::path::{Path, PathBuf};

use gps_biped::gps::TrainConfig;
use gps_biped::gps::run_state::RunState;
use gps_biped::grid::Grid;
use gps_biped::plot::RunMetrics;
use gps_biped::policy::{Policy, PolicyMeta};
use gps_biped::simbicon::Gait;
use gps_biped::terrain::Terrain;
use proptest::prelude::*;

mod common;
use common::repo;

/// One edit of a file's bytes; positions wrap around the file's length.
#[derive(Debug, Clone)]
enum Mutation {
    Truncate(usize),
    Flip(usize, u8),
    DropLine(usize),
    DuplicateLine(usize),
    /// The `k`-th number in the text becomes this token.
    Number(usize, &'static str),
}

const TOKENS: [&str; 14] = [
    "1e308",
    "-1e308",
    "1e-320",
    "-1",
    "0",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "18446744073709551616",
    "\"x\"",
    "[]",
    "{}",
    "true",
];

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        any::<usize>().prop_map(Mutation::Truncate),
        (any::<usize>(), 1u8..=255).prop_map(|(i, b)| Mutation::Flip(i, b)),
        any::<usize>().prop_map(Mutation::DropLine),
        any::<usize>().prop_map(Mutation::DuplicateLine),
        (any::<usize>(), prop::sample::select(TOKENS.to_vec()))
            .prop_map(|(k, t)| Mutation::Number(k, t)),
    ]
}

fn apply(original: &[u8], mutations: &[Mutation]) -> Vec<u8> {
    let mut bytes = original.to_vec();
    for m in mutations {
        if bytes.is_empty() {
            break;
        }
        let lines =
            |b: &[u8]| -> Vec<Vec<u8>> { b.split(|&c| c == b'\n').map(<[u8]>::to_vec).collect() };
        match *m {
            Mutation::Truncate(i) => bytes.truncate(i % bytes.len()),
            Mutation::Flip(i, b) => {
                let n = bytes.len();
                bytes[i % n] ^= b;
            }
            Mutation::DropLine(i) => {
                let mut l = lines(&bytes);
                let n = l.len();
                l.remove(i % n);
                bytes = l.join(&b'\n');
            }
            Mutation::DuplicateLine(i) => {
                let mut l = lines(&bytes);
                let n = l.len();
                let line = l[i % n].clone();
                l.insert(i % n, line);
                bytes = l.join(&b'\n');
            }
            Mutation::Number(k, token) => {
                let text = String::from_utf8_lossy(&bytes).into_owned();
                let numbers: Vec<(usize, usize)> = {
                    let b = text.as_bytes();
                    let mut out = Vec::new();
                    let mut i = 0;
                    while i < b.len() {
                        if b[i].is_ascii_digit() {
                            let start = i;
                            while i < b.len() && (b[i].is_ascii_digit() || b".eE+-".contains(&b[i]))
                            {
                                i += 1;
                            }
                            out.push((start, i));
                        } else {
                            i += 1;
                        }
                    }
                    out
                };
                if let Some(&(a, b)) = numbers.get(k % numbers.len().max(1)) {
                    bytes = format!("{}{token}{}", &text[..a], &text[b..]).into_bytes();
                }
            }
        }
    }
    bytes
}

fn config() -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(256);
    ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// A scratch directory for this process and file kind.
fn scratch(kind: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gps-parsers-{kind}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn mutated(original: &Path) -> impl Strategy<Value = Vec<u8>> {
    let bytes = std::fs::read(original).unwrap();
    prop::collection::vec(mutation(), 1..4).prop_map(move |m| apply(&bytes, &m))
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn configs(text in mutated(&repo().join("experiments/deep50.toml"))) {
        let _ = TrainConfig::parse(&String::from_utf8_lossy(&text), "a mutated config");
    }

    #[test]
    fn recurrent_configs(text in mutated(&repo().join("experiments/rnn20-relu.toml"))) {
        let _ = TrainConfig::parse(&String::from_utf8_lossy(&text), "a mutated config");
    }

    #[test]
    fn future_work_configs(text in mutated(&repo().join("tests/fixtures/future-work.toml"))) {
        let _ = TrainConfig::parse(&String::from_utf8_lossy(&text), "a mutated config");
    }

    #[test]
    fn future_work_grids(bytes in mutated(&repo().join("experiments/grids/future-work-tuning.toml"))) {
        let dir = scratch("future-grid");
        let path = dir.join("grid.toml");
        std::fs::write(&path, &bytes).unwrap();
        let _ = Grid::load(&path, Some(dir.join("root")), Some(dir.join("record")));
    }

    #[test]
    fn grid_files(bytes in mutated(&repo().join("experiments/grids/paper.toml"))) {
        let dir = scratch("grid");
        let path = dir.join("grid.toml");
        std::fs::write(&path, &bytes).unwrap();
        let _ = Grid::load(&path, Some(dir.join("root")), Some(dir.join("record")));
    }

    #[test]
    fn terrain_files(bytes in mutated(&repo().join("experiments/terrains/train-00.json"))) {
        let path = scratch("terrain").join("t.json");
        std::fs::write(&path, &bytes).unwrap();
        let _ = Terrain::load(&path);
    }

    #[test]
    fn gaits(bytes in mutated(&repo().join("experiments/simbicon.toml"))) {
        let path = scratch("gait").join("gait.toml");
        std::fs::write(&path, &bytes).unwrap();
        let _ = Gait::load(&path);
    }

    #[test]
    fn policy_files(bytes in mutated(&repo().join("models/reference/deep50/policy.json"))) {
        let dir = scratch("policy");
        std::fs::copy(repo().join("models/reference/deep50/best.bpk"), dir.join("best.bpk")).unwrap();
        std::fs::write(dir.join("policy.json"), &bytes).unwrap();
        let _ = PolicyMeta::load(&dir.join("best.bpk"));
        let _ = Policy::load(&dir.join("best.bpk"), &burn::tensor::Device::flex());
    }

    #[test]
    fn checkpoints(bytes in mutated(&repo().join("models/reference/deep50/best.bpk"))) {
        let dir = scratch("checkpoint");
        std::fs::copy(repo().join("models/reference/deep50/policy.json"), dir.join("policy.json")).unwrap();
        std::fs::write(dir.join("best.bpk"), &bytes).unwrap();
        let _ = Policy::load(&dir.join("best.bpk"), &burn::tensor::Device::flex());
    }

    #[test]
    fn run_states(bytes in mutated(&repo().join("tests/fixtures/smoke-state.json"))) {
        let dir = scratch("state");
        std::fs::write(dir.join("state.json"), &bytes).unwrap();
        let _ = RunState::load(&dir);
    }

    #[test]
    fn metrics_lines(bytes in mutated(&repo().join("experiments/results/deep50-estrin/metrics.jsonl"))) {
        let dir = scratch("metrics");
        std::fs::write(dir.join("metrics.jsonl"), &bytes).unwrap();
        let _ = RunMetrics::load(&dir);
    }
}

/// The future-work files are mutated from valid ones: the config parses with its
/// curriculum and Φ-only dropout, and the tuning grid loads with its labels and baseline.
#[test]
fn the_future_work_originals_are_valid() {
    let text = std::fs::read_to_string(repo().join("tests/fixtures/future-work.toml")).unwrap();
    let config = TrainConfig::parse(&text, "the fixture").unwrap();
    assert_eq!(config.policy.dropout.rates(), &[0.2, 0.2]);
    assert!(!config.policy.dropout_in_fit);
    assert_eq!(config.gps.curriculum.unwrap().stages, [2, 5, 10]);
    let dir = scratch("future-grid-original");
    let grid = Grid::load(
        &repo().join("experiments/grids/future-work-tuning.toml"),
        Some(dir.join("root")),
        Some(dir.join("record")),
    )
    .unwrap();
    assert!(grid.baseline.is_some());
    assert!(grid.cells.iter().all(|c| c.variant.is_some()));
}
