//! `export` against the Rust policy: each of the twelve committed paper-grid networks
//! is exported, rebuilt by `python/gps_biped/policy.py` in numpy (and in PyTorch where it
//! is installed), and driven through the same 40 steps of features; its torques equal the
//! Rust policy's to 1e-5. Needs `python3` with numpy (`.ci/run` installs it).

use std::path::Path;
use std::process::Command;

use gps_biped::policy::{InferencePolicy, Policy};

mod common;
use common::{fails_with, ok, repo};

const NETS: [&str; 12] = [
    "shallow50",
    "shallow50-relu",
    "shallow100",
    "shallow100-relu",
    "deep20",
    "deep20-relu",
    "deep50",
    "deep50-relu",
    "rnn20",
    "rnn20-relu",
    "rnn50",
    "rnn50-relu",
];

/// A deterministic value in [-1, 1).
fn noise(k: usize) -> f64 {
    let x = (k as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ 0x2545_f491_4f6c_dd1d;
    let x = x.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    ((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

#[test]
fn exported_policies_act_as_the_rust_policies_in_numpy() {
    let dir = common::scratch("export", "nets");
    let device = burn::tensor::Device::flex();
    let mut cases = Vec::new();
    for (n, net) in NETS.iter().enumerate() {
        let model = repo().join(format!(
            "experiments/results/paper-grid/cells/{net}-t10-s0/best.bpk"
        ));
        let out = dir.join(format!("{net}.safetensors"));
        ok(&Command::new(env!("CARGO_BIN_EXE_export"))
            .args([
                "--model",
                model.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ])
            .output()
            .unwrap());
        // 40 steps of features within two standard deviations of the policy's inputs.
        let policy = Policy::load(&model, &device).unwrap();
        let norm = &policy.normalization;
        let features: Vec<Vec<f64>> = (0..40)
            .map(|t| {
                (0..norm.feature_mean.len())
                    .map(|k| {
                        norm.feature_mean[k]
                            + 2.0 * norm.feature_std[k] * noise(n * 10_000 + t * 100 + k)
                    })
                    .collect()
            })
            .collect();
        let inference = InferencePolicy::new(&policy);
        let mut state = inference.initial_state();
        let actions: Vec<Vec<f64>> = features
            .iter()
            .map(|f| inference.mean(f, &mut state).to_vec())
            .collect();
        cases.push(serde_json::json!({
            "net": net, "file": out, "features": features, "actions": actions,
        }));
    }
    let cases_file = dir.join("cases.json");
    std::fs::write(&cases_file, serde_json::to_string(&cases).unwrap()).unwrap();
    let script = r#"
import json, sys
import numpy as np
from gps_biped.policy import load
try:
    import torch
except ImportError:
    torch = None
worst = {}
for case in json.load(open(sys.argv[1])):
    policy = load(case["file"])
    expected = np.array(case["actions"])
    state = policy.initial_state()
    got = []
    for f in case["features"]:
        u, state = policy.act(np.array(f), state)
        got.append(u)
    err = np.abs(np.array(got) - expected) / (1.0 + np.abs(expected))
    worst[case["net"]] = float(err.max())
    if torch is not None:
        net, state, got = policy.to_torch(), None, []
        with torch.no_grad():
            for f in case["features"]:
                u, state = net(torch.tensor(f, dtype=torch.float64), state)
                got.append(u.numpy())
        err = np.abs(np.array(got) - expected) / (1.0 + np.abs(expected))
        worst[case["net"] + " (torch)"] = float(err.max())
print(json.dumps(worst))
"#;
    let out = Command::new("python3")
        .args(["-c", script, cases_file.to_str().unwrap()])
        .env("PYTHONPATH", repo().join("python"))
        .output()
        .expect("python3 runs (it needs numpy: pip install numpy)");
    ok(&out);
    let worst: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(out.stdout.trim_ascii()).unwrap();
    assert!(worst.len() >= NETS.len(), "{worst:?}");
    for (net, err) in &worst {
        let err = err.as_f64().unwrap();
        assert!(
            err < 1e-5,
            "{net}: exported torques differ by {err:e} (relative)"
        );
    }
    println!("{worst:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn export_refuses_a_bad_output_name_and_a_missing_model() {
    let dir = common::scratch("export", "bad");
    let model = repo().join("experiments/results/paper-grid/cells/deep50-t10-s0/best.bpk");
    let run = |model: &Path, out: &Path| {
        Command::new(env!("CARGO_BIN_EXE_export"))
            .args([
                "--model",
                model.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ])
            .output()
            .unwrap()
    };
    fails_with(&run(&model, &dir.join("x.bin")), "must end in .safetensors");
    fails_with(
        &run(&dir.join("none.bpk"), &dir.join("x.safetensors")),
        "cannot load the policy",
    );
    assert!(!dir.join("x.safetensors").exists());
    std::fs::remove_dir_all(&dir).ok();
}
