//! `train` and `eval` end to end at smoke scale: a real GPS run, its TensorBoard event
//! file read back record by record (length and masked CRC-32C checked, protobuf fields
//! decoded here, independently of the writer), resume after a kill, and bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gps-train-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `experiments/smoke.toml` with its outputs moved under `dir`.
fn smoke_config(dir: &Path, extra: &str) -> PathBuf {
    let text = std::fs::read_to_string(root().join("experiments/smoke.toml")).unwrap();
    let text = format!(
        "runs_dir = {:?}\nmodels_dir = {:?}\n{extra}\n{text}",
        dir.join("runs"),
        dir.join("models")
    );
    let path = dir.join("smoke.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn train(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_train"))
        .args(args)
        .output()
        .unwrap()
}

fn last_json(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().expect("some output");
    serde_json::from_str(last).unwrap_or_else(|e| panic!("last line is not JSON ({e}): {last}"))
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0x82f6_3b78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn masked(crc: u32) -> u32 {
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn varint(buf: &[u8], pos: &mut usize) -> u64 {
    let mut v = 0u64;
    let mut shift = 0;
    loop {
        let b = buf[*pos];
        *pos += 1;
        v |= u64::from(b & 0x7f) << shift;
        if b & 0x80 == 0 {
            return v;
        }
        shift += 7;
    }
}

/// Protobuf fields of one message: (field number, wire type, bytes or value).
fn fields(buf: &[u8]) -> Vec<(u64, u8, Vec<u8>)> {
    let mut out = Vec::new();
    let mut pos = 0;
    while pos < buf.len() {
        let key = varint(buf, &mut pos);
        let (field, wire) = (key >> 3, (key & 7) as u8);
        let value = match wire {
            0 => varint(buf, &mut pos).to_le_bytes().to_vec(),
            1 => {
                pos += 8;
                buf[pos - 8..pos].to_vec()
            }
            2 => {
                let len = varint(buf, &mut pos) as usize;
                pos += len;
                buf[pos - len..pos].to_vec()
            }
            5 => {
                pos += 4;
                buf[pos - 4..pos].to_vec()
            }
            w => panic!("unexpected wire type {w}"),
        };
        out.push((field, wire, value));
    }
    out
}

/// Every (step, tag, value) scalar of a TensorBoard event file.
fn read_scalars(path: &Path) -> Vec<(i64, String, f32)> {
    let bytes = std::fs::read(path).unwrap();
    let mut pos = 0;
    let mut scalars = Vec::new();
    while pos < bytes.len() {
        let len_bytes = &bytes[pos..pos + 8];
        let len = u64::from_le_bytes(len_bytes.try_into().unwrap()) as usize;
        let len_crc = u32::from_le_bytes(bytes[pos + 8..pos + 12].try_into().unwrap());
        assert_eq!(len_crc, masked(crc32c(len_bytes)), "length CRC");
        let data = &bytes[pos + 12..pos + 12 + len];
        let data_crc =
            u32::from_le_bytes(bytes[pos + 12 + len..pos + 16 + len].try_into().unwrap());
        assert_eq!(data_crc, masked(crc32c(data)), "data CRC");
        pos += 16 + len;
        // Event: 2 = step (int64), 5 = summary.
        let event = fields(data);
        let step = event
            .iter()
            .find(|f| f.0 == 2)
            .map(|f| i64::from_le_bytes(f.2[..8].try_into().unwrap()))
            .unwrap_or(0);
        for (_, _, summary) in event.iter().filter(|f| f.0 == 5) {
            // Summary: 1 = repeated Value { 1 = tag, 2 = simple_value }.
            for (_, _, value) in fields(summary).iter().filter(|f| f.0 == 1) {
                let v = fields(value);
                let tag = v
                    .iter()
                    .find(|f| f.0 == 1)
                    .map(|f| String::from_utf8(f.2.clone()).unwrap());
                let x = v
                    .iter()
                    .find(|f| f.0 == 2)
                    .map(|f| f32::from_le_bytes(f.2[..4].try_into().unwrap()));
                if let (Some(tag), Some(x)) = (tag, x) {
                    scalars.push((step, tag, x));
                }
            }
        }
    }
    scalars
}

fn event_file(dir: &Path) -> PathBuf {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("events.out.tfevents")
        })
        .expect("an event file")
}

#[test]
fn smoke_training_improves_on_its_initialization_logs_and_evaluates() {
    let dir = scratch("smoke");
    let config = smoke_config(&dir, "");
    let out = train(&["--config", config.to_str().unwrap()]);
    ok(&out);
    let json = last_json(&out);
    for key in [
        "run",
        "architecture",
        "train_terrains",
        "iterations",
        "train_success",
        "test_success",
        "seconds",
        "checkpoint",
        "logdir",
    ] {
        assert!(json.get(key).is_some(), "missing {key}: {json}");
    }
    assert_eq!(json["iterations"], 3);
    assert!(
        json["final_estimate"].as_f64().unwrap() > json["initial_estimate"].as_f64().unwrap(),
        "GPS should improve on the supervised initialization: {json}"
    );

    // The event file, read independently of the writer.
    let logdir = PathBuf::from(json["logdir"].as_str().unwrap());
    let scalars = read_scalars(&event_file(&logdir));
    for tag in [
        "gps/phi",
        "gps/estimated_return",
        "gps/wr",
        "gps/accepted",
        "gps/samples",
        "eval/train_success",
        "eval/test_success",
        "init/supervised_loss",
        "time/optimize_seconds",
        "time/sample_seconds",
    ] {
        assert!(scalars.iter().any(|s| s.1 == tag), "no scalar {tag}");
    }
    let steps: Vec<i64> = scalars
        .iter()
        .filter(|s| s.1 == "gps/wr")
        .map(|s| s.0)
        .collect();
    assert_eq!(steps, vec![0, 1, 2, 3]);
    // The plain-text record holds the same numbers.
    let jsonl = std::fs::read_to_string(logdir.join("metrics.jsonl")).unwrap();
    assert_eq!(jsonl.lines().count(), 4);
    let last: serde_json::Value = serde_json::from_str(jsonl.lines().last().unwrap()).unwrap();
    let tb_wr = scalars.iter().rfind(|s| s.1 == "gps/wr").unwrap().2;
    assert!(
        (last["gps/wr"].as_f64().unwrap() - f64::from(tb_wr)).abs() < 1e-6 * f64::from(tb_wr).abs()
    );

    // Evaluate the checkpoint.
    let model = json["checkpoint"].as_str().unwrap();
    let png = dir.join("eval.png");
    let out = Command::new(env!("CARGO_BIN_EXE_eval"))
        .args([
            "--model",
            model,
            "--terrain",
            "test-00",
            "--trials",
            "2",
            "--steps",
            "100",
        ])
        .args(["--render", png.to_str().unwrap()])
        .output()
        .unwrap();
    ok(&out);
    let eval = last_json(&out);
    assert_eq!(eval["trials"], 2);
    assert_eq!(eval["per_terrain"][0]["name"], "test-00");
    assert!(eval["success_rate"].as_f64().is_some() && eval["mean_return"].as_f64().is_some());
    assert!(png.metadata().unwrap().len() > 1000);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_killed_run_resumes_to_the_same_result_as_an_uninterrupted_one() {
    let whole = scratch("whole");
    let out = train(&["--config", smoke_config(&whole, "").to_str().unwrap()]);
    ok(&out);
    let expected = last_json(&out);

    let parted = scratch("parted");
    let config = smoke_config(&parted, "");
    let state = parted.join("models/smoke/state.json");
    let mut child = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(["--config", config.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Kill it once the first iteration is checkpointed, in the middle of the second.
    let start = Instant::now();
    loop {
        let done = std::fs::read_to_string(&state)
            .ok()
            .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
            .is_some_and(|v| v["completed"].as_u64().unwrap_or(0) >= 1);
        if done {
            break;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run ended ({status}) before its first checkpoint");
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "the run never checkpointed"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(
        child.try_wait().unwrap().is_none(),
        "the run finished before it could be killed"
    );
    child.kill().unwrap();
    child.wait().unwrap();
    let out = train(&["--config", config.to_str().unwrap(), "--resume"]);
    ok(&out);
    let resumed = last_json(&out);
    for key in [
        "train_success",
        "test_success",
        "final_estimate",
        "initial_estimate",
        "best_iteration",
        "iterations",
    ] {
        assert_eq!(
            resumed[key], expected[key],
            "{key}: {resumed} vs {expected}"
        );
    }
    // Every iteration's numbers match too (Φ, estimates, w_r, decisions, successes).
    let history = |dir: &Path| {
        let state: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("models/smoke/state.json")).unwrap(),
        )
        .unwrap();
        let mut h = state["history"].clone();
        for it in h.as_array_mut().unwrap() {
            for key in ["optimize_seconds", "sample_seconds", "eval_seconds"] {
                it.as_object_mut().unwrap().remove(key);
            }
        }
        (h, state["sampled"].clone())
    };
    assert_eq!(history(&parted), history(&whole));
    // A finished run refuses to be overwritten without --resume.
    let out = train(&["--config", config.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--resume"));
    std::fs::remove_dir_all(&whole).ok();
    std::fs::remove_dir_all(&parted).ok();
}

fn fails_with(out: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "should fail: {stderr}");
    assert!(
        stderr.contains(needle),
        "error should mention '{needle}': {stderr}"
    );
}

#[test]
fn bad_configs_and_checkpoints_give_clear_errors() {
    let dir = scratch("bad");
    let unknown = smoke_config(&dir, "learning_rat = 3");
    fails_with(
        &train(&["--config", unknown.to_str().unwrap()]),
        "learning_rat",
    );
    fails_with(&train(&["--config", "no-such-experiment"]), "not found");
    let path = dir.join("bad-value.toml");
    let text = std::fs::read_to_string(root().join("experiments/smoke.toml"))
        .unwrap()
        .replace("hidden = 20", "hidden = 0");
    std::fs::write(&path, text).unwrap();
    fails_with(&train(&["--config", path.to_str().unwrap()]), "hidden");
    // A recurrent net cannot be fitted on independent time steps.
    let text = std::fs::read_to_string(root().join("experiments/rnn20.toml"))
        .unwrap()
        .replace("minibatch = 32", "minibatch_steps = 4096");
    std::fs::write(&path, text).unwrap();
    fails_with(
        &train(&["--config", path.to_str().unwrap()]),
        "minibatch_steps",
    );
    // --describe works on every experiment.
    for name in ["deep50.toml", "rnn20", "shallow100-relu"] {
        let out = train(&["--config", name, "--describe"]);
        ok(&out);
        assert!(last_json(&out)["weights_and_biases"].as_u64().unwrap() > 1000);
    }
    let eval = |model: &Path| {
        Command::new(env!("CARGO_BIN_EXE_eval"))
            .args([
                "--model",
                model.to_str().unwrap(),
                "--trials",
                "1",
                "--steps",
                "10",
            ])
            .output()
            .unwrap()
    };
    fails_with(&eval(&dir.join("missing.bpk")), "cannot read");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_corrupt_checkpoint_stops_a_resume_and_leaves_the_files_alone() {
    let dir = scratch("corrupt");
    let config = smoke_config(&dir, "");
    let out = train(&["--config", config.to_str().unwrap(), "--iterations", "1"]);
    ok(&out);
    let models = dir.join("models/smoke");
    // NaN weights in the best checkpoint: rejected, and nothing is rewritten.
    let init = std::fs::read(models.join("init.bpk")).unwrap();
    let mut bad = init.clone();
    let n = bad.len();
    for b in &mut bad[n - 64..] {
        *b = 0xff;
    }
    std::fs::write(models.join("best.bpk"), &bad).unwrap();
    let state_before = std::fs::read(models.join("state.json")).unwrap();
    let out = train(&[
        "--config",
        config.to_str().unwrap(),
        "--resume",
        "--iterations",
        "2",
    ]);
    fails_with(&out, "best.bpk");
    assert_eq!(std::fs::read(models.join("best.bpk")).unwrap(), bad);
    assert_eq!(
        std::fs::read(models.join("state.json")).unwrap(),
        state_before
    );
    assert_eq!(std::fs::read(models.join("init.bpk")).unwrap(), init);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn dagger_rounds_run_for_feed_forward_and_recurrent_nets() {
    for (name, arch, optimizer, keep_best) in [
        ("ff", "deep", "minibatch_steps = 512", false),
        ("rnn", "recurrent", "minibatch = 4", true),
    ] {
        let dir = scratch(&format!("dagger-{name}"));
        let extra = format!(
            "dagger = {{ rounds = 2, trials = 2, keep_best = {keep_best}, optimizer = {{ method = \"adam\", iterations = 20, {optimizer} }} }}"
        );
        let config = smoke_config(&dir, &extra);
        let text = std::fs::read_to_string(&config).unwrap().replace(
            "architecture = \"deep\"",
            &format!("architecture = \"{arch}\""),
        );
        std::fs::write(&config, text).unwrap();
        let out = train(&["--config", config.to_str().unwrap(), "--iterations", "0"]);
        ok(&out);
        let stdout = String::from_utf8_lossy(&out.stdout);
        for round in 1..=2 {
            assert!(
                stdout.contains(&format!("DAgger round {round}:")),
                "{name}: no round {round} in\n{stdout}"
            );
        }
        assert_eq!(stdout.contains("DAgger keeps"), keep_best, "{stdout}");
        let json = last_json(&out);
        assert_eq!(json["iterations"], 0, "{json}");
        assert!(json["initial_estimate"].as_f64().unwrap().is_finite());
        std::fs::remove_dir_all(&dir).ok();
    }
}
