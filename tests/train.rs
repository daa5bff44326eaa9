//! `train` and `eval` end to end at smoke scale: a real GPS run, its TensorBoard event
//! file read back record by record (length and masked CRC-32C checked, protobuf fields
//! decoded here, independently of the writer), resume after a kill, and bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

mod common;
use common::{fails_with, ok, repo as root, snapshot_files};

fn scratch(name: &str) -> PathBuf {
    common::scratch("train", name)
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

/// `train --config <config> --resume` with more arguments.
fn resume(config: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["--config", config.to_str().unwrap(), "--resume"];
    args.extend_from_slice(extra);
    train(&args)
}

fn last_json(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().expect("some output");
    serde_json::from_str(last).unwrap_or_else(|e| panic!("last line is not JSON ({e}): {last}"))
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

/// Protobuf fields of one message.
type Fields = Vec<(u64, u8, Vec<u8>)>;

/// Every event of a TensorBoard event file (record lengths and masked CRC-32Cs
/// checked): its step and the fields of each of its summary values.
fn events(path: &Path) -> Vec<(i64, Vec<Fields>)> {
    let bytes = std::fs::read(path).unwrap();
    let (mut pos, mut out) = (0, Vec::new());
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
        // Event: 2 = step (int64), 5 = summary { 1 = repeated Value }.
        let event = fields(data);
        let step = event
            .iter()
            .find(|f| f.0 == 2)
            .map(|f| i64::from_le_bytes(f.2[..8].try_into().unwrap()))
            .unwrap_or(0);
        let values = event
            .iter()
            .filter(|f| f.0 == 5)
            .flat_map(|(_, _, summary)| fields(summary))
            .filter(|f| f.0 == 1)
            .map(|(_, _, value)| fields(&value))
            .collect();
        out.push((step, values));
    }
    out
}

/// The tag of a summary value (field 1) and its field `number` of wire type `wire`.
fn tagged(value: &Fields, number: u64, wire: u8) -> Option<(String, Vec<u8>)> {
    let tag = value.iter().find(|f| f.0 == 1)?;
    let field = value.iter().find(|f| f.0 == number && f.1 == wire)?;
    Some((String::from_utf8(tag.2.clone()).unwrap(), field.2.clone()))
}

/// Every (step, tag, value) scalar (Value field 2, simple_value) of an event file.
fn read_scalars(path: &Path) -> Vec<(i64, String, f32)> {
    events(path)
        .into_iter()
        .flat_map(|(step, values)| {
            values.into_iter().filter_map(move |v| {
                let (tag, x) = tagged(&v, 2, 5)?;
                Some((step, tag, f32::from_le_bytes(x[..4].try_into().unwrap())))
            })
        })
        .collect()
}

/// Every (step, tag, encoded PNG) image (Value field 4, Image { 4 = encoded image }).
fn read_images(path: &Path) -> Vec<(i64, String, Vec<u8>)> {
    events(path)
        .into_iter()
        .flat_map(|(step, values)| {
            values.into_iter().filter_map(move |v| {
                let (tag, image) = tagged(&v, 4, 2)?;
                let png = fields(&image).into_iter().find(|f| f.0 == 4)?.2;
                Some((step, tag, png))
            })
        })
        .collect()
}

/// A PNG's width and height, decoded whole (every pixel read).
fn png_size(bytes: &[u8]) -> (u32, u32) {
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .expect("a PNG");
    let mut pixels = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut pixels).expect("its pixels decode");
    assert!(
        pixels.iter().any(|&p| p != pixels[0]),
        "not a blank picture"
    );
    (info.width, info.height)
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
        "val_success",
        "test_success",
        "seconds",
        "cpu_seconds",
        "checkpoint",
        "logdir",
    ] {
        assert!(json.get(key).is_some(), "missing {key}: {json}");
    }
    // The CPU time it used: some, and no more than the machine's cores could give it
    // in its wall time.
    let cores = std::thread::available_parallelism().unwrap().get() as f64;
    let cpu = json["cpu_seconds"].as_f64().unwrap();
    assert!(
        cpu > 0.0 && cpu <= cores * json["seconds"].as_f64().unwrap() + 1.0,
        "{json}"
    );
    assert_eq!(json["iterations"], 3);
    // GPS found a better policy by its own criterion: some candidate was accepted, its
    // estimate above θ*'s on that iteration's samples. (The final and initial estimates
    // are on the final sample set, which θ* was not chosen on: they may go either way.)
    let best = json["best_iteration"].as_u64().unwrap() as usize;
    assert!(best >= 1, "GPS accepted no candidate: {json}");
    // Every acceptance improved the estimate over θ*'s on that iteration's samples,
    // every rejection did not, and θ* is the last accepted candidate.
    let models = PathBuf::from(json["checkpoint"].as_str().unwrap())
        .parent()
        .unwrap()
        .to_path_buf();
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(models.join("state.json")).unwrap()).unwrap();
    let history = state["history"].as_array().unwrap();
    let mut last_accepted = 0;
    for it in history {
        let (candidate, incumbent) = (
            it["estimated_return"].as_f64().unwrap(),
            it["best_estimated_return"].as_f64().unwrap(),
        );
        if it["accepted"].as_bool().unwrap() {
            assert!(candidate > incumbent, "accepted without improving: {it}");
            last_accepted = it["iteration"].as_u64().unwrap() as usize;
        } else {
            assert!(candidate <= incumbent, "rejected an improvement: {it}");
        }
    }
    assert_eq!(best, last_accepted, "{json}");
    assert_eq!(state["best_checkpoint"], format!("iter-{best:03}"));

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
        "eval/val_success",
        "eval/test_success",
        "init/supervised_loss",
        "time/optimize_seconds",
        "time/sample_seconds",
        "gps/effective_samples",
        "gps/guiding_weight",
    ] {
        assert!(scalars.iter().any(|s| s.1 == tag), "no scalar {tag}");
    }
    // Normalized weights: a share in [0, 1], and between one sample and all of them
    // (the smoke run's terrain holds at most 16 guiding + 4 × (3 + 1) policy samples).
    for s in scalars.iter().filter(|s| s.1 == "gps/guiding_weight") {
        assert!(
            (0.0..=1.0 + 1e-6).contains(&f64::from(s.2)),
            "guiding weight {}",
            s.2
        );
    }
    for s in scalars.iter().filter(|s| s.1 == "gps/effective_samples") {
        assert!(
            (1.0 - 1e-6..=32.0).contains(&f64::from(s.2)),
            "effective samples {}",
            s.2
        );
    }
    check_weight_shares(&scalars, 3, &["train-00"]);
    let steps: Vec<i64> = scalars
        .iter()
        .filter(|s| s.1 == "gps/wr")
        .map(|s| s.0)
        .collect();
    assert_eq!(steps, vec![0, 1, 2, 3]);
    // θ*'s rollouts on a training and a test terrain, as images, at every step.
    let images = read_images(&event_file(&logdir));
    for tag in ["rollout/train/train-00", "rollout/test/test-00"] {
        let steps: Vec<i64> = images.iter().filter(|i| i.1 == tag).map(|i| i.0).collect();
        assert_eq!(steps, vec![0, 1, 2, 3], "{tag}");
    }
    let (w, h) = png_size(&images[0].2);
    assert!(w > 400 && h > 100, "{w}×{h}");
    // The curves: written by train at the end, and by plot for any runs.
    assert_eq!(
        png_size(&std::fs::read(logdir.join("curves.png")).unwrap()),
        (1200, 1600)
    );
    let cmp = dir.join("cmp.svg");
    let out = Command::new(env!("CARGO_BIN_EXE_plot"))
        .args([
            logdir.to_str().unwrap(),
            logdir.to_str().unwrap(),
            "--out",
            cmp.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    ok(&out);
    let svg = std::fs::read_to_string(&cmp).unwrap();
    assert!(svg.contains("<svg"));
    assert!(
        svg.contains("importance weight on"),
        "no weight-share panel"
    );
    let png = dir.join("curves.png");
    let out = Command::new(env!("CARGO_BIN_EXE_plot"))
        .args([logdir.to_str().unwrap(), "--out", png.to_str().unwrap()])
        .output()
        .unwrap();
    ok(&out);
    assert_eq!(png_size(&std::fs::read(&png).unwrap()), (1200, 1600));
    let corrupt = dir.join("corrupt.jsonl");
    std::fs::write(&corrupt, "{\"step\": 0}\n{\"step\": 1\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_plot"))
        .args([corrupt.to_str().unwrap(), "--out", png.to_str().unwrap()])
        .output()
        .unwrap();
    fails_with(&out, "line 2");
    // The plain-text record holds the same numbers.
    let jsonl = std::fs::read_to_string(logdir.join("metrics.jsonl")).unwrap();
    assert_eq!(jsonl.lines().count(), 4);
    let accepted: serde_json::Value =
        serde_json::from_str(jsonl.lines().nth(best).unwrap()).unwrap();
    assert_eq!(accepted["gps/accepted"], 1.0, "{accepted}");
    assert!(
        accepted["gps/estimated_return"].as_f64().unwrap()
            > accepted["gps/best_estimated_return"].as_f64().unwrap(),
        "{accepted}"
    );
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
    // `eval` reproduces the run's own final evaluation bit for bit: the same trials, seeds
    // and floating-point environment (serde_json writes and reads f64 exactly).
    let out = Command::new(env!("CARGO_BIN_EXE_eval"))
        .args([
            "--model",
            model,
            "--terrain",
            "test-00",
            "--terrain",
            "test-01",
            "--trials",
            "2",
            "--steps",
            "200",
        ])
        .output()
        .unwrap();
    ok(&out);
    let eval = last_json(&out);
    let record: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("models/smoke/result.json")).unwrap(),
    )
    .unwrap();
    let recorded = &record["evaluations"]["test"];
    assert_eq!(eval["per_terrain"], recorded["per_terrain"]);
    for key in [
        "success_rate",
        "mean_return",
        "mean_speed",
        "mean_head_height",
    ] {
        assert_eq!(
            eval[key].as_f64().map(f64::to_bits),
            recorded[key].as_f64().map(f64::to_bits),
            "{key}: eval {} vs train {}",
            eval[key],
            recorded[key]
        );
    }
    // `--set train` is the run's own training terrains, as policy.json records them.
    let out = Command::new(env!("CARGO_BIN_EXE_eval"))
        .args([
            "--model", model, "--set", "train", "--trials", "1", "--steps", "50",
        ])
        .output()
        .unwrap();
    ok(&out);
    let eval = last_json(&out);
    assert_eq!(eval["terrains"], 1);
    assert_eq!(eval["per_terrain"][0]["name"], "train-00");
    assert_eq!(eval["trained_on"]["run"], "smoke");
    // The run's result, written atomically beside its checkpoints.
    let result: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("models/smoke/result.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(result["final_estimate"], json["final_estimate"]);
    std::fs::remove_dir_all(&dir).ok();
}

/// `train` with extra environment variables, its standard error read line by line.
fn spawn_train(args: &[&str], env: &[(&str, &str)]) -> std::process::Child {
    let mut command = Command::new(env!("CARGO_BIN_EXE_train"));
    command
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    for (k, v) in env {
        command.env(k, v);
    }
    command.spawn().unwrap()
}

/// Every kill point of a whole run, in order (`GPS_BIPED_KILL_POINTS=list`), and the
/// run's final JSON.
fn kill_points(args: &[&str]) -> (Vec<String>, serde_json::Value) {
    let out = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(args)
        .env("GPS_BIPED_KILL_POINTS", "list")
        .output()
        .unwrap();
    ok(&out);
    let points = String::from_utf8_lossy(&out.stderr)
        .lines()
        .filter_map(|l| l.strip_prefix("kill-point "))
        .map(|l| l.split_once(' ').unwrap().1.to_string())
        .collect();
    (points, last_json(&out))
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// Runs `train` until its `n`-th kill point, then SIGKILLs it there.
fn kill_at(args: &[&str], n: usize) -> String {
    use std::io::BufRead;
    let mut child = spawn_train(args, &[("GPS_BIPED_KILL_AT", &n.to_string())]);
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if line.starts_with("kill-point ") && line.ends_with("waiting for SIGKILL") {
                tx.send(line).ok();
                return;
            }
        }
    });
    let line = match rx.recv_timeout(Duration::from_secs(600)) {
        Ok(line) => line,
        Err(_) => {
            let status = child.try_wait().unwrap();
            child.kill().ok();
            panic!("kill point {n} never came (the run: {status:?})");
        }
    };
    assert!(
        child.try_wait().unwrap().is_none(),
        "stopped at {line}, then exited"
    );
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    line
}

/// The parts of a run that must not depend on how often it was interrupted: the final
/// JSON without timings and paths, and the state's history, sampled policies and
/// logged numbers without timings.
fn outcome(json: &serde_json::Value, models: &Path) -> serde_json::Value {
    let mut json = json.clone();
    // (`result.json` adds the full evaluations, which the summary line leaves out.)
    for key in [
        "seconds",
        "cpu_seconds",
        "checkpoint",
        "logdir",
        "evaluations",
    ] {
        json.as_object_mut().unwrap().remove(key);
    }
    let mut state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(models.join("state.json")).unwrap()).unwrap();
    for it in state["history"].as_array_mut().unwrap() {
        for key in [
            "optimize_seconds",
            "sample_seconds",
            "eval_seconds",
            "adaptive_seconds",
        ] {
            it.as_object_mut().unwrap().remove(key);
        }
    }
    for m in state["metrics"].as_array_mut().unwrap() {
        m["values"]
            .as_object_mut()
            .unwrap()
            .retain(|k, _| !k.starts_with("time/"));
    }
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(models.join("result.json")).unwrap())
            .unwrap();
    assert_eq!(result["train_success"], json["train_success"]);
    serde_json::json!({
        "summary": json,
        "history": state["history"],
        "sampled": state["sampled"],
        "metrics": state["metrics"],
        "best_checkpoint": state["best_checkpoint"],
    })
}

/// The logs hold every step 0..=iterations exactly once, in one event file and in
/// `metrics.jsonl`, and the two agree.
fn check_logs(logdir: &Path, iterations: i64, terrains: &[&str]) {
    let events: Vec<PathBuf> = std::fs::read_dir(logdir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("events.out.tfevents")
        })
        .collect();
    assert_eq!(events.len(), 1, "{events:?}");
    let scalars = read_scalars(&events[0]);
    check_weight_shares(&scalars, iterations, terrains);
    let steps: Vec<i64> = scalars
        .iter()
        .filter(|s| s.1 == "gps/wr")
        .map(|s| s.0)
        .collect();
    assert_eq!(steps, (0..=iterations).collect::<Vec<_>>());
    let jsonl = std::fs::read_to_string(logdir.join("metrics.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = jsonl
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let steps: Vec<i64> = lines.iter().map(|l| l["step"].as_i64().unwrap()).collect();
    assert_eq!(steps, (0..=iterations).collect::<Vec<_>>());
    for (line, step) in lines.iter().zip(0..) {
        let tb = scalars
            .iter()
            .find(|s| s.0 == step && s.1 == "gps/wr")
            .unwrap()
            .2;
        let v = line["gps/wr"].as_f64().unwrap();
        assert!(
            (v - f64::from(tb)).abs() <= 1e-6 * v.abs(),
            "step {step}: {v} vs {tb}"
        );
    }
}

/// The weight-share diagnostic, read back from the event file: at every iteration the
/// new policy's weight on guiding, earlier and its own samples sums to one, overall and
/// in each tenth of the trajectory, and each terrain GPS trained on has an effective
/// sample count (with one terrain, the mean).
fn check_weight_shares(scalars: &[(i64, String, f32)], iterations: i64, terrains: &[&str]) {
    for step in 1..=iterations {
        let get = |tag: &str| {
            scalars
                .iter()
                .find(|s| s.0 == step && s.1 == tag)
                .map(|s| f64::from(s.2))
        };
        let at = |tag: &str| get(tag).unwrap_or_else(|| panic!("no {tag} at step {step}"));
        let total = at("weights/guiding") + at("weights/earlier") + at("weights/newest");
        assert!(
            (total - 1.0).abs() < 1e-4,
            "step {step}: shares sum to {total}"
        );
        for bin in 0..10 {
            let total: f64 = ["guiding", "earlier", "newest"]
                .iter()
                .map(|g| at(&format!("weights/{g}_by_time/{bin}")))
                .sum();
            assert!(
                (total - 1.0).abs() < 1e-4,
                "step {step} tenth {bin}: {total}"
            );
        }
        assert!(at("weights/newest") > 0.0, "step {step}");
        let counts: Vec<f64> = terrains
            .iter()
            .filter_map(|t| get(&format!("weights/effective_samples/{t}")))
            .collect();
        assert!(!counts.is_empty(), "step {step}: no effective sample count");
        for &ess in &counts {
            assert!((1.0 - 1e-6..=200.0).contains(&ess), "{ess}");
        }
        let mean = counts.iter().sum::<f64>() / counts.len() as f64;
        let logged = at("gps/effective_samples");
        assert!((mean - logged).abs() < 1e-3 * logged, "{mean} vs {logged}");
    }
}

/// `train`'s arguments for a config and a DDP cache directory.
fn config_and_cache(config: &Path, cache: &Path) -> Vec<String> {
    vec![
        "--config".into(),
        config.to_str().unwrap().into(),
        "--cache-dir".into(),
        cache.to_str().unwrap().into(),
    ]
}

/// The uninterrupted smoke run the kill tests compare against, made once per test
/// binary (the first test to ask makes it; the others wait): its kill points with DDP
/// computed and with DDP from the cache, its outcome, and the DDP cache it filled, which
/// every warm run of this binary reuses.
struct Reference {
    cache: PathBuf,
    cold_points: Vec<String>,
    warm_points: Vec<String>,
    expected: serde_json::Value,
}

fn reference() -> &'static Reference {
    static REFERENCE: std::sync::OnceLock<Reference> = std::sync::OnceLock::new();
    REFERENCE.get_or_init(|| {
        let base = scratch("reference");
        let cache = base.join("cache");
        // With DDP computed (its kill points include DDP's) …
        let whole = base.join("whole");
        std::fs::create_dir_all(&whole).unwrap();
        let args = config_and_cache(&smoke_config(&whole, ""), &cache);
        let (cold_points, json) = kill_points(&strs(&args));
        let expected = outcome(&json, &whole.join("models/smoke"));
        check_logs(&whole.join("runs/smoke"), 3, &["train-00"]);
        // … and again with DDP from the cache: the same result.
        let again = base.join("again");
        std::fs::create_dir_all(&again).unwrap();
        let args = config_and_cache(&smoke_config(&again, ""), &cache);
        let (warm_points, json) = kill_points(&strs(&args));
        assert_eq!(outcome(&json, &again.join("models/smoke")), expected);
        Reference {
            cache,
            cold_points,
            warm_points,
            expected,
        }
    })
}

/// The `which`-th fraction of the kill points whose label contains `label`, as the
/// 1-based number `GPS_BIPED_KILL_AT` takes.
fn nth_point(points: &[String], label: &str, which: f64) -> usize {
    let at: Vec<usize> = (0..points.len())
        .filter(|&i| points[i].contains(label))
        .collect();
    assert!(!at.is_empty(), "no kill point '{label}' in {points:?}");
    at[((at.len() - 1) as f64 * which).round() as usize] + 1
}

/// Kills a smoke run at each instant (a kill point's label and which of its
/// occurrences), resumes it, and checks that it ends as the uninterrupted run did, with
/// every step logged once. `cold`: each run starts with an empty DDP cache of its own,
/// so the kill can land inside DDP.
fn kill_and_resume(name: &str, cold: bool, instants: &[(&str, f64)]) {
    let reference = reference();
    let points = if cold {
        &reference.cold_points
    } else {
        &reference.warm_points
    };
    let numbered: Vec<(usize, &str)> = instants
        .iter()
        .map(|&(label, which)| (nth_point(points, label, which), label))
        .collect();
    kill_at_each(name, cold, &numbered);
}

/// [`kill_and_resume`] at kill points given by number (1-based), each with the label
/// it must carry.
fn kill_at_each(name: &str, cold: bool, points: &[(usize, &str)]) {
    let reference = reference();
    let base = scratch(name);
    for (i, &(n, label)) in points.iter().enumerate() {
        let dir = base.join(format!("kill-{i:03}"));
        std::fs::create_dir_all(&dir).unwrap();
        let cache = if cold {
            base.join(format!("cache-{i:03}"))
        } else {
            reference.cache.clone()
        };
        let args = config_and_cache(&smoke_config(&dir, ""), &cache);
        let line = kill_at(&strs(&args), n);
        println!("killed at {line}");
        assert!(
            line.contains(label),
            "asked for '{label}', killed at {line}"
        );
        let mut resume = args.clone();
        resume.push("--resume".into());
        let out = train(&strs(&resume));
        ok(&out);
        assert_eq!(
            outcome(&last_json(&out), &dir.join("models/smoke")),
            reference.expected,
            "killed at {line}"
        );
        check_logs(&dir.join("runs/smoke"), 3, &["train-00"]);
        std::fs::remove_dir_all(&dir).ok();
    }
    std::fs::remove_dir_all(&base).ok();
}

#[test]
fn a_run_killed_in_ddps_first_iteration_resumes_to_the_uninterrupted_result() {
    kill_and_resume("kill-ddp-first", true, &[("DDP iteration", 0.0)]);
}

#[test]
fn a_run_killed_in_ddps_last_iteration_resumes_to_the_uninterrupted_result() {
    kill_and_resume("kill-ddp-last", true, &[("DDP iteration", 1.0)]);
}

#[test]
fn a_run_killed_during_its_initialization_resumes_to_the_uninterrupted_result() {
    kill_and_resume(
        "kill-init",
        false,
        &[
            ("supervised", 0.5),
            ("write init.bpk: before the rename", 0.0),
            ("write policy.json: renamed", 0.0),
            ("evaluate on the validation terrains", 0.0),
            ("write state.json: before the rename", 0.0),
            ("write state.json: renamed", 0.0),
            ("sampling", 0.1),
        ],
    );
}

/// The reference's second run read its guiding samples back from the cache its first
/// run wrote, and ended as the first did. A damaged entry is never trusted: a run with
/// it draws the samples again, ends the same, and leaves a whole entry behind.
#[test]
fn damaged_cached_guiding_samples_are_drawn_again_to_the_same_result() {
    let reference = reference();
    let base = scratch("damaged-samples");
    let cache = base.join("cache");
    // The reference's cache, but for files other runs are writing right now.
    let mut entries = Vec::new();
    for sub in ["", "guiding-samples"] {
        std::fs::create_dir_all(cache.join(sub)).unwrap();
        for entry in std::fs::read_dir(reference.cache.join(sub))
            .unwrap()
            .flatten()
        {
            let name = entry.file_name().to_string_lossy().into_owned();
            let keep = name.ends_with(".json") || name.ends_with(".bin");
            if entry.path().is_file() && keep && !name.starts_with('.') {
                std::fs::copy(entry.path(), cache.join(sub).join(&name)).unwrap();
                if name.ends_with(".bin") {
                    entries.push(cache.join(sub).join(&name));
                }
            }
        }
    }
    assert!(
        !entries.is_empty(),
        "the reference run cached its guiding samples"
    );
    let whole: Vec<Vec<u8>> = entries.iter().map(|e| std::fs::read(e).unwrap()).collect();
    for (entry, bytes) in entries.iter().zip(&whole) {
        let mut damaged = bytes.clone();
        let at = damaged.len() / 3;
        damaged[at] ^= 1;
        std::fs::write(entry, damaged).unwrap();
    }
    let dir = base.join("run");
    std::fs::create_dir_all(&dir).unwrap();
    let out = train(&strs(&config_and_cache(&smoke_config(&dir, ""), &cache)));
    ok(&out);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("ignoring the cached guiding samples"),
        "the damage was noticed"
    );
    assert_eq!(
        outcome(&last_json(&out), &dir.join("models/smoke")),
        reference.expected
    );
    let rewritten: Vec<Vec<u8>> = entries.iter().map(|e| std::fs::read(e).unwrap()).collect();
    assert!(
        whole.iter().any(|w| rewritten.contains(w)),
        "the smoke run's entry is whole again"
    );
    std::fs::remove_dir_all(&base).ok();
}

#[test]
fn theta_star_is_evaluated_once_per_checkpoint() {
    // A rejected iteration keeps θ*, whose evaluation the fixed seeds would repeat to
    // the bit: it is evaluated once for θ⁰ and once per accepted iteration, and the
    // final report is the last one's.
    let reference = reference();
    let history = reference.expected["history"].as_array().unwrap();
    let accepted = history.iter().filter(|h| h["accepted"] == true).count();
    assert!(
        accepted < history.len(),
        "the smoke run rejects no step: {history:?}"
    );
    let evaluations = |points: &[String]| {
        points
            .iter()
            .filter(|p| p.contains("evaluate on the test terrains"))
            .count()
    };
    assert_eq!(evaluations(&reference.warm_points), 1 + accepted);
    assert_eq!(evaluations(&reference.cold_points), 1 + accepted);
    // The numbers logged at every iteration are θ*'s: a rejection repeats the last.
    for pair in history.windows(2) {
        if pair[1]["accepted"] == false {
            for key in ["train_success", "val_success", "test_success"] {
                assert_eq!(pair[0][key], pair[1][key], "{key}: {pair:?}");
            }
        }
    }
}

#[test]
fn a_run_killed_during_its_iterations_resumes_to_the_uninterrupted_result() {
    kill_and_resume(
        "kill-iterations",
        false,
        &[
            ("optimize Φ", 0.5),
            ("write iter-002.bpk: renamed", 0.0),
            ("sampling", 0.7),
            ("write best.bpk: before the rename", 0.6),
            ("metrics.jsonl appended", 0.5),
            ("write state.json: renamed", 1.0),
            ("evaluate on the test terrains", 1.0),
            ("write result.json: before the rename", 0.0),
        ],
    );
}

/// Every kill point of the run rather than a spread of them: each DDP iteration from
/// an empty cache, then every later instant with DDP cached (about 690 in all, some 5 s
/// each on 2 cores), so not in the default run:
/// `cargo test --release --test train -- --ignored`.
#[test]
#[ignore]
fn a_run_killed_at_every_instant_resumes_to_the_uninterrupted_result() {
    let reference = reference();
    let ddp: Vec<(usize, &str)> = (0..reference.cold_points.len())
        .filter(|&i| reference.cold_points[i].contains("DDP iteration"))
        .map(|i| (i + 1, "DDP iteration"))
        .collect();
    kill_at_each("kill-every-ddp", true, &ddp);
    let every: Vec<(usize, &str)> = reference
        .warm_points
        .iter()
        .enumerate()
        .map(|(i, label)| (i + 1, label.as_str()))
        .collect();
    kill_at_each("kill-every", false, &every);
}

#[test]
fn a_second_process_on_a_running_run_is_refused_at_once_and_the_first_finishes_alone() {
    let reference = reference();
    let base = scratch("two-processes");
    let args = config_and_cache(&smoke_config(&base, ""), &reference.cache);
    // The first process pauses at a kill point inside its GPS iterations …
    let go = base.join("go");
    let n = nth_point(&reference.warm_points, "optimize Φ", 0.5);
    let mut first = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(&args)
        .env("GPS_BIPED_KILL_AT", n.to_string())
        .env("GPS_BIPED_PAUSE_UNTIL", &go)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = first.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if line.contains("paused until") {
                tx.send(()).ok();
            }
        }
    });
    rx.recv_timeout(Duration::from_secs(600))
        .expect("the first process never paused");
    let models = base.join("models");
    let before = snapshot_files(&models);
    // … a second one on the same run, fresh or resuming, is refused, naming the holder.
    for extra in [&[][..], &["--resume"][..]] {
        let mut second = strs(&args);
        second.extend_from_slice(extra);
        let out = train(&second);
        fails_with(&out, &format!("PID {}", first.id()));
        fails_with(&out, "in use by another process");
    }
    assert_eq!(
        snapshot_files(&models),
        before,
        "the refusals changed files"
    );
    // The first then finishes with the lone run's result.
    std::fs::write(&go, "").unwrap();
    let out = first.wait_with_output().unwrap();
    ok(&out);
    assert_eq!(
        outcome(&last_json(&out), &base.join("models/smoke")),
        reference.expected
    );
    // Its lock went with it: a resume of the finished run is not refused.
    ok(&train(&[&strs(&args)[..], &["--resume"]].concat()));
    std::fs::remove_dir_all(&base).ok();
}

#[test]
fn a_closed_standard_output_does_not_end_a_training() {
    let reference = reference();
    let base = scratch("closed-pipe");
    let args = config_and_cache(&smoke_config(&base, ""), &reference.cache);
    let mut child = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(&args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // `train | head -1`: one line read, then the pipe closed.
    let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut first = String::new();
    std::io::BufRead::read_line(&mut stdout, &mut first).unwrap();
    drop(stdout);
    let status = child.wait().unwrap();
    assert!(status.success(), "{status:?} after the line {first:?}");
    let models = base.join("models/smoke");
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(models.join("result.json")).unwrap())
            .unwrap();
    assert_eq!(outcome(&result, &models), reference.expected);
    std::fs::remove_dir_all(&base).ok();
}

/// A size-limited tmpfs mounted at `dir` for as long as the value lives (root only).
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Option<Self> {
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            return None;
        }
        std::fs::create_dir_all(dir).unwrap();
        let status = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .status()
            .ok()?;
        status.success().then(|| Self(dir.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        Command::new("umount").arg(&self.0).status().ok();
    }
}

#[test]
fn a_full_disk_ends_the_run_with_a_clear_error_and_a_resume_finishes_it() {
    let reference = reference();
    let base = scratch("full-disk");
    let Some(disk) = Tmpfs::mount(&base.join("disk"), "16m") else {
        println!("skipped: mounting a size-limited tmpfs needs root");
        return;
    };
    let args = config_and_cache(&smoke_config(&disk.0, ""), &reference.cache);
    // The run pauses inside its second GPS iteration; meanwhile the disk fills up.
    let go = base.join("go");
    let n = nth_point(&reference.warm_points, "optimize Φ", 0.5);
    let mut child = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(&args)
        .env("GPS_BIPED_KILL_AT", n.to_string())
        .env("GPS_BIPED_PAUSE_UNTIL", &go)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = child.stderr.take().unwrap();
    let mut seen = Vec::new();
    {
        use std::io::Read;
        let mut byte = [0u8; 1];
        while !String::from_utf8_lossy(&seen).contains("paused until") {
            assert_eq!(stderr.read(&mut byte).unwrap(), 1, "the run never paused");
            seen.push(byte[0]);
        }
    }
    let state_path = disk.0.join("models/smoke/state.json");
    let filler = disk.0.join("filler");
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&filler).unwrap();
        let block = vec![0u8; 1 << 16];
        while f.write_all(&block).is_ok() {}
        while f.write_all(&block[..512]).is_ok() {}
    }
    std::fs::write(&go, "").unwrap();
    let status = child.wait().unwrap();
    std::io::Read::read_to_end(&mut stderr, &mut seen).unwrap();
    let stderr = String::from_utf8_lossy(&seen);
    assert!(!status.success(), "the run went on on a full disk");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("error:"), "{stderr}");
    assert!(
        stderr.contains(disk.0.to_str().unwrap()),
        "the error names no file on the full disk: {stderr}"
    );
    // The last committed state is intact, …
    let state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&state_path).unwrap()).unwrap();
    assert!(state["completed"].as_u64().is_some(), "{state}");
    // … no half-written file is left to fill the disk further, …
    let partial: Vec<_> = snapshot_files(&disk.0)
        .into_keys()
        .filter(|p| p.to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(partial.is_empty(), "partial files left behind: {partial:?}");
    // … and once space is freed a resume ends as the uninterrupted run did.
    std::fs::remove_file(&filler).unwrap();
    let mut resume = strs(&args);
    resume.push("--resume");
    let out = train(&resume);
    ok(&out);
    assert_eq!(
        outcome(&last_json(&out), &disk.0.join("models/smoke")),
        reference.expected
    );
    check_logs(&disk.0.join("runs/smoke"), 3, &["train-00"]);
    drop(disk);
    std::fs::remove_dir_all(&base).ok();
}

#[test]
fn adaptive_guiding_samples_join_the_mixture_and_a_killed_run_resumes_to_the_same_result() {
    let base = scratch("adaptive");
    // DDP's first distribution from the shared cache; the adaptive steps run anyway.
    let cache = reference().cache.clone();
    let args_for = |dir: &Path| -> Vec<String> {
        std::fs::create_dir_all(dir).unwrap();
        let config = smoke_config(dir, "");
        let text = std::fs::read_to_string(&config).unwrap().replace(
            "[gps]\n",
            "[gps]\nadaptive_guiding = true\nadaptive_samples = 4\nadaptive_ddp_iterations = 2\n",
        );
        std::fs::write(&config, text).unwrap();
        config_and_cache(&config, &cache)
    };
    let whole = base.join("whole");
    let (points, json) = kill_points(&strs(&args_for(&whole)));
    let models = whole.join("models/smoke");
    let expected = outcome(&json, &models);
    // Every iteration added one DDP source pulled toward its candidate, its
    // distribution saved in the run before the state named it.
    let guiding: Vec<&str> = expected["sampled"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|s| s["guiding"].as_str())
        .collect();
    assert_eq!(guiding, ["guiding-001", "guiding-002", "guiding-003"]);
    for g in &guiding {
        let text = std::fs::read_to_string(models.join(g).join("train-00.json")).unwrap();
        let dist: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(dist["states"].as_array().unwrap().len(), 200);
    }
    let mut previous = 0;
    for it in expected["history"].as_array().unwrap() {
        let success = it["adaptive_guiding_success"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&success), "{success}");
        // 4 on-policy and 4 adaptive guiding samples per iteration (and θ*'s 4 again
        // after a rejection).
        let samples = it["samples"].as_u64().unwrap();
        let rejected = u64::from(!it["accepted"].as_bool().unwrap());
        if previous > 0 {
            assert_eq!(samples, previous + 8 + 4 * rejected, "{it}");
        }
        previous = samples;
    }
    check_logs(&whole.join("runs/smoke"), 3, &["train-00"]);

    // Killed inside an adaptive DDP, then resumed: the same run.
    let adaptive: Vec<usize> = (0..points.len())
        .filter(|&i| points[i].contains("adaptive DDP iteration"))
        .collect();
    assert!(!adaptive.is_empty(), "no adaptive DDP in {points:?}");
    let killed = base.join("killed");
    let args = args_for(&killed);
    let line = kill_at(&strs(&args), adaptive[adaptive.len() / 2] + 1);
    let mut resume = args.clone();
    resume.push("--resume".into());
    let out = train(&strs(&resume));
    ok(&out);
    assert_eq!(
        outcome(&last_json(&out), &killed.join("models/smoke")),
        expected,
        "killed at {line}"
    );
    std::fs::remove_dir_all(&base).ok();
}

/// The smoke run with the paper's future work on: two training terrains taken one and
/// then both by a curriculum (stage 1 for one iteration), and dropout on both hidden
/// layers.
fn future_work_args(dir: &Path, cache: &Path) -> Vec<String> {
    std::fs::create_dir_all(dir).unwrap();
    let config = smoke_config(dir, "");
    let text = std::fs::read_to_string(&config)
        .unwrap()
        .replace(
            "train_terrains = [\"train-00\"]",
            "train_terrains = [\"train-00\", \"train-01\"]",
        )
        .replace(
            "activation = \"softplus\"\n",
            "activation = \"softplus\"\ndropout = [0.2, 0.2]\n",
        )
        + "\n[gps.curriculum]\nstages = [1, 2]\nstage_iterations = [1]\n";
    std::fs::write(&config, text).unwrap();
    config_and_cache(&config, cache)
}

#[test]
fn a_run_with_a_curriculum_and_dropout_keeps_its_budget_and_a_killed_one_resumes_to_the_same_result()
 {
    let base = scratch("future-work");
    let cache = reference().cache.clone();
    let whole = base.join("whole");
    let (points, json) = kill_points(&strs(&future_work_args(&whole, &cache)));
    let models = whole.join("models/smoke");
    let expected = outcome(&json, &models);
    // Stage 1 (iteration 1) trains on one terrain, stage 2 on both.
    let history = expected["history"].as_array().unwrap();
    let terrains: Vec<u64> = history
        .iter()
        .map(|it| it["curriculum_terrains"].as_u64().unwrap())
        .collect();
    assert_eq!(terrains, [1, 2, 2]);
    // Every draw takes 4 × 2 trials, however many terrains are active: the baseline's
    // budget. The samples drawn at stage 1 lie on one terrain.
    let sampled = expected["sampled"].as_array().unwrap();
    assert_eq!(
        json["on_policy_samples"].as_u64().unwrap(),
        8 * sampled.len() as u64,
        "{json}"
    );
    let stage_one = sampled.iter().filter(|s| s["terrains"] == 1).count();
    assert!(stage_one >= 2, "θ⁰ and θ_1 draw in stage 1: {sampled:?}");
    // Each iteration logs the terrains it trained on, and the weights on each.
    let scalars = read_scalars(&event_file(&whole.join("runs/smoke")));
    check_weight_shares(&scalars, 3, &["train-00", "train-01"]);
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(models.join("state.json")).unwrap()).unwrap();
    let order = state["curriculum"]["order"].as_array().unwrap();
    assert_eq!(order.len(), 2);
    let first = order[0].as_str().unwrap();
    let at_one = |tag: &str| scalars.iter().any(|s| s.0 == 1 && s.1 == tag);
    assert!(at_one(&format!("weights/effective_samples/{first}")));
    let second = order[1].as_str().unwrap();
    assert!(!at_one(&format!("weights/effective_samples/{second}")));
    // Dropout is recorded with the policy, and evaluation runs the deterministic net.
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(models.join("policy.json")).unwrap())
            .unwrap();
    assert_eq!(
        meta["config"]["dropout"],
        serde_json::json!([0.2, 0.2]),
        "{meta}"
    );

    // Killed in stage 1, at the commit that starts stage 2, and in stage 2; resumed.
    let commits: Vec<usize> = (0..points.len())
        .filter(|&i| points[i].contains("write state.json: before the rename"))
        .collect();
    // Commits: θ⁰, θ⁰'s samples, then one per iteration; the third ends stage 1.
    let instants = [
        nth_point(&points, "optimize Φ", 0.2),
        commits[2] + 1,
        nth_point(&points, "sampling", 0.9),
    ];
    for (i, n) in instants.into_iter().enumerate() {
        let dir = base.join(format!("kill-{i}"));
        let args = future_work_args(&dir, &cache);
        let line = kill_at(&strs(&args), n);
        let mut resume = args.clone();
        resume.push("--resume".into());
        let out = train(&strs(&resume));
        ok(&out);
        assert_eq!(
            outcome(&last_json(&out), &dir.join("models/smoke")),
            expected,
            "killed at {line}"
        );
    }
    std::fs::remove_dir_all(&base).ok();
}

#[test]
fn a_curriculum_fitting_all_terrains_starts_from_the_baselines_initialization() {
    // θ⁰ of a curriculum with `fit_all_terrains` is the run's without a curriculum, to
    // the bit; by default it imitates the first stage's terrain only, and differs.
    let base = scratch("fit-all");
    let cache = reference().cache.clone();
    let init_of = |name: &str, edit: &dyn Fn(String) -> String| -> Vec<f64> {
        let dir = base.join(name);
        let mut args = future_work_args(&dir, &cache);
        let config = PathBuf::from(&args[1]);
        let text = edit(std::fs::read_to_string(&config).unwrap());
        std::fs::write(&config, text).unwrap();
        args.extend(["--iterations".into(), "2".into()]);
        ok(&train(&strs(&args)));
        // The weights and the normalization (the checkpoint's bytes hold parameter ids).
        let device = burn::tensor::Device::flex();
        let policy =
            gps_biped::policy::Policy::load(&dir.join("models/smoke/init.bpk"), &device).unwrap();
        let mut values = gps_biped::policy::InferencePolicy::flat_parameters(&policy.net);
        values.extend(&policy.normalization.feature_mean);
        values
    };
    let fit_all = init_of("fit-all", &|t| {
        t.replace(
            "stage_iterations = [1]\n",
            "stage_iterations = [1]\nfit_all_terrains = true\n",
        )
    });
    let none = init_of("none", &|t| {
        let cut = t.find("\n[gps.curriculum]").unwrap();
        t[..cut].to_string()
    });
    let first_stage = init_of("first-stage", &|t| t);
    assert!(
        fit_all == none,
        "θ⁰ with fit_all_terrains is not the baseline's"
    );
    assert!(
        first_stage != none,
        "θ⁰ of the first stage alone equals the baseline's"
    );
    std::fs::remove_dir_all(&base).ok();
}

#[test]
fn a_resume_refuses_a_changed_config_naming_its_keys_and_may_extend_the_iterations() {
    let dir = scratch("changed");
    let config = smoke_config(&dir, "");
    let out = train(&["--config", config.to_str().unwrap(), "--iterations", "1"]);
    ok(&out);
    let before = snapshot_files(&dir);
    let text = std::fs::read_to_string(&config)
        .unwrap()
        .replace("wr_initial = 1.0", "wr_initial = 2.0")
        .replace("hidden = 20", "hidden = 21");
    let changed = dir.join("changed.toml");
    std::fs::write(&changed, text).unwrap();
    let before_changed = snapshot_files(&dir);
    let out = train(&["--config", changed.to_str().unwrap(), "--resume"]);
    fails_with(&out, "gps.wr_initial (1.0 → 2.0)");
    fails_with(&out, "policy.hidden (20 → 21)");
    assert_eq!(
        snapshot_files(&dir),
        before_changed,
        "a refused resume changed files"
    );
    // Another seed or device is refused the same way.
    let out = resume(&config, &["--seed", "5"]);
    fails_with(&out, "seed (0 → 5)");
    // More iterations extend the run: iteration 2 follows the committed one.
    std::fs::remove_file(&changed).unwrap();
    assert_eq!(snapshot_files(&dir), before);
    let out = resume(&config, &["--iterations", "2"]);
    ok(&out);
    assert_eq!(last_json(&out)["iterations"], 2);
    check_logs(&dir.join("runs/smoke"), 2, &["train-00"]);
    // … and fewer would undo some.
    let out = resume(&config, &["--iterations", "1"]);
    fails_with(&out, "would undo");
    // Resuming nothing is an error; so is a new run where logs of another one lie.
    std::fs::create_dir_all(dir.join("other")).unwrap();
    let other = smoke_config(&dir.join("other"), "");
    fails_with(
        &train(&["--config", other.to_str().unwrap(), "--resume"]),
        "no run",
    );
    std::fs::create_dir_all(dir.join("other/runs/smoke")).unwrap();
    std::fs::write(dir.join("other/runs/smoke/metrics.jsonl"), "{}\n").unwrap();
    fails_with(
        &train(&["--config", other.to_str().unwrap()]),
        "holds the logs of an earlier run",
    );
    std::fs::remove_dir_all(&dir).ok();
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
    let valid = smoke_config(&dir, "");
    fails_with(
        &train(&["--config", valid.to_str().unwrap(), "--out", "reference"]),
        "reserved",
    );
    let path = dir.join("bad-value.toml");
    let text = std::fs::read_to_string(root().join("experiments/smoke.toml"))
        .unwrap()
        .replace("hidden = 20", "hidden = 0");
    std::fs::write(&path, text).unwrap();
    fails_with(&train(&["--config", path.to_str().unwrap()]), "hidden");
    for (ignored, message) in [("[30]", "not a feature index"), ("[29, 29]", "twice")] {
        let path = smoke_config(&dir, &format!("ignored_features = {ignored}"));
        fails_with(&train(&["--config", path.to_str().unwrap()]), message);
    }
    // Adaptive guiding needs a positive weight, and DDP's offsets on SIMBICON itself.
    for (extra, message) in [
        ("adaptive_weight = 0.0", "gps.adaptive_weight"),
        ("adaptive_ddp_iterations = 0", "gps.adaptive_ddp_iterations"),
    ] {
        let text = std::fs::read_to_string(root().join("experiments/smoke.toml"))
            .unwrap()
            .replace(
                "[gps]\n",
                &format!("[gps]\nadaptive_guiding = true\n{extra}\n"),
            );
        std::fs::write(&path, text).unwrap();
        fails_with(&train(&["--config", path.to_str().unwrap()]), message);
    }
    let text = std::fs::read_to_string(root().join("experiments/smoke.toml"))
        .unwrap()
        .replace("[gps]\n", "[gps]\nadaptive_guiding = true\n")
        .replace("[ddp]\n", "[ddp]\nbase = \"linearized\"\n");
    std::fs::write(&path, text).unwrap();
    fails_with(&train(&["--config", path.to_str().unwrap()]), "ddp.base");
    // DDP's settings, steps and trials are checked before DDP runs: each would fail
    // (NaN derivatives, a degenerate distribution, a trial that cannot fail) only later.
    for (from, to, message) in [
        (
            "robust_trials = 4",
            "robust_trials = 4\ntemperature = 0.0",
            "ddp.temperature",
        ),
        (
            "robust_trials = 4",
            "robust_trials = 4\neps_state = 0.0",
            "ddp.eps_state",
        ),
        (
            "robust_trials = 4",
            "robust_trials = 4\neps_action = -5.0",
            "ddp.eps_action",
        ),
        (
            "robust_trials = 4",
            "robust_trials = 4000",
            "ddp.robust_trials",
        ),
        ("steps = 200", "steps = 0", "control steps"),
        ("steps = 200", "steps = 100001", "control steps"),
        ("eval_trials = 2", "eval_trials = 0", "eval_trials"),
        ("eval_trials = 2", "eval_trials = 1001", "eval_trials"),
    ] {
        let text = std::fs::read_to_string(root().join("experiments/smoke.toml"))
            .unwrap()
            .replacen(from, to, 1);
        assert!(text.contains(to), "{to}");
        std::fs::write(&path, text).unwrap();
        let out = train(&["--config", path.to_str().unwrap()]);
        fails_with(&out, message);
        assert!(
            !String::from_utf8_lossy(&out.stdout).contains("guiding samples"),
            "{message}: refused only after DDP"
        );
    }
    // Every output is tried before DDP runs: a log directory or DDP cache that cannot
    // be made (here, under a file) is an error naming it.
    let blocker = dir.join("a-file");
    std::fs::write(&blocker, "").unwrap();
    let smoke = std::fs::read_to_string(root().join("experiments/smoke.toml")).unwrap();
    let unwritable_logs = dir.join("unwritable-logs.toml");
    std::fs::write(
        &unwritable_logs,
        format!(
            "runs_dir = {:?}\nmodels_dir = {:?}\n{smoke}",
            blocker.join("runs"),
            dir.join("models-a")
        ),
    )
    .unwrap();
    let writable = dir.join("writable.toml");
    std::fs::write(
        &writable,
        format!(
            "runs_dir = {:?}\nmodels_dir = {:?}\n{smoke}",
            dir.join("runs-b"),
            dir.join("models-b")
        ),
    )
    .unwrap();
    let no_cache = blocker.join("cache");
    for (args, needle) in [
        (
            vec!["--config", unwritable_logs.to_str().unwrap()],
            "log directory",
        ),
        (
            vec![
                "--config",
                writable.to_str().unwrap(),
                "--cache-dir",
                no_cache.to_str().unwrap(),
            ],
            "DDP cache",
        ),
    ] {
        let out = train(&args);
        fails_with(&out, needle);
        fails_with(&out, blocker.to_str().unwrap());
        assert!(
            !String::from_utf8_lossy(&out.stdout).contains("guiding samples"),
            "{needle}: found only after DDP"
        );
    }
    // A recurrent net cannot be fitted on independent time steps.
    let text = std::fs::read_to_string(root().join("experiments/rnn20.toml"))
        .unwrap()
        .replace("minibatch = 32", "minibatch_steps = 4096");
    std::fs::write(&path, text).unwrap();
    fails_with(
        &train(&["--config", path.to_str().unwrap()]),
        "minibatch_steps",
    );
    // Every committed experiment parses, validates and builds its network.
    let mut names: Vec<String> = std::fs::read_dir(root().join("experiments"))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".toml") && !n.starts_with("simbicon"))
        .collect();
    names.sort();
    assert_eq!(names.len(), 25, "{names:?}");
    for name in &names {
        let out = train(&["--config", name, "--describe"]);
        ok(&out);
        let json = last_json(&out);
        assert!(json["weights_and_biases"].as_u64().unwrap() > 1000);
        // The twelve networks come in both recipes: `<net>.toml` is the paper's,
        // `<net>-dagger.toml` adds DAgger.
        let recipe = if name.ends_with("-dagger.toml") {
            "dagger"
        } else {
            "paper"
        };
        assert_eq!(json["recipe"], recipe, "{name}");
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
    // NaN weights in the checkpoint the state names as θ*: rejected, nothing rewritten.
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(models.join("state.json")).unwrap()).unwrap();
    let name = format!("{}.bpk", state["best_checkpoint"].as_str().unwrap());
    let mut bad = std::fs::read(models.join(&name)).unwrap();
    let n = bad.len();
    for b in &mut bad[n - 64..] {
        *b = 0xff;
    }
    std::fs::write(models.join(&name), &bad).unwrap();
    let before = snapshot_files(&dir);
    let out = resume(&config, &["--iterations", "2"]);
    fails_with(&out, &name);
    assert_eq!(snapshot_files(&dir), before);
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

#[test]
fn the_own_success_rule_accepts_only_candidates_whose_own_samples_walk_no_less() {
    // `gps.acceptance = "own-success"`: θ_k becomes θ* only if its estimate beats θ*'s
    // and its own samples walk at least as often as θ*'s own samples. θ*'s own samples
    // after an accepted iteration are exactly that candidate's: the next iteration's
    // comparison starts from the same numbers. (The smoke policy's samples rarely walk,
    // so here the rule mostly decides as the estimate does; the per-terrain means it
    // compares are checked against hand-computed ones in `gps::tests`.)
    let dir = scratch("own-success");
    std::fs::create_dir_all(&dir).unwrap();
    let config = smoke_config(&dir, "");
    let text = std::fs::read_to_string(&config)
        .unwrap()
        .replace("[gps]\n", "[gps]\nacceptance = \"own-success\"\n");
    std::fs::write(&config, text).unwrap();
    let out = train(&strs(&config_and_cache(&config, &reference().cache)));
    ok(&out);
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("models/smoke/state.json")).unwrap(),
    )
    .unwrap();
    let history = state["history"].as_array().unwrap();
    assert_eq!(history.len(), 3);
    let number = |it: &serde_json::Value, key: &str| {
        it[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key} is not logged: {it}"))
    };
    for it in history {
        let by_estimate = number(it, "estimated_return") > number(it, "best_estimated_return");
        let by_own = number(it, "own_success") >= number(it, "best_own_success");
        assert_eq!(
            it["accepted"].as_bool().unwrap(),
            by_estimate && by_own,
            "{it}"
        );
        // The candidate's own walking is the iteration's on-policy success (one terrain).
        assert_eq!(number(it, "own_success"), number(it, "on_policy_success"));
    }
    assert_eq!(
        history[0]["accepted"], true,
        "the smoke run accepts its first step"
    );
    for pair in history.windows(2) {
        if pair[0]["accepted"] == true {
            for key in ["return", "success"] {
                assert_eq!(
                    number(&pair[1], &format!("best_own_{key}")),
                    number(&pair[0], &format!("own_{key}")),
                    "{key}: {pair:?}"
                );
            }
        }
    }
    // Both returns reach the metrics, beside the estimates.
    let metrics = std::fs::read_to_string(dir.join("runs/smoke/metrics.jsonl")).unwrap();
    for key in [
        "own_return",
        "best_own_return",
        "own_success",
        "best_own_success",
    ] {
        assert!(metrics.contains(&format!("gps/{key}")), "{key}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
