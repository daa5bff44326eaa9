//! The smoke run end to end: it accepts a step its estimate prefers, logs every curve
//! and picture, and `eval` reproduces its final evaluation bit for bit.

use super::*;

#[test]
fn smoke_training_accepts_an_estimated_improvement_logs_and_evaluates() {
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
    let out = eval(&[
        "--model",
        model,
        "--terrain",
        "test-00",
        "--trials",
        "2",
        "--steps",
        "100",
        "--render",
        png.to_str().unwrap(),
    ]);
    ok(&out);
    let report = last_json(&out);
    assert_eq!(report["trials"], 2);
    assert_eq!(report["per_terrain"][0]["name"], "test-00");
    assert!(report["success_rate"].as_f64().is_some() && report["mean_return"].as_f64().is_some());
    assert!(png.metadata().unwrap().len() > 1000);
    // `eval` reproduces the run's own final evaluation bit for bit: the same trials, seeds
    // and floating-point environment (serde_json writes and reads f64 exactly).
    let out = eval(&[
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
    ]);
    ok(&out);
    let report = last_json(&out);
    let record: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("models/smoke/result.json")).unwrap(),
    )
    .unwrap();
    let recorded = &record["evaluations"]["test"];
    assert_eq!(report["per_terrain"], recorded["per_terrain"]);
    for key in [
        "success_rate",
        "mean_return",
        "mean_speed",
        "mean_head_height",
    ] {
        assert_eq!(
            report[key].as_f64().map(f64::to_bits),
            recorded[key].as_f64().map(f64::to_bits),
            "{key}: eval {} vs train {}",
            report[key],
            recorded[key]
        );
    }
    // `--set train` is the run's own training terrains, as policy.json records them.
    let out = eval(&[
        "--model", model, "--set", "train", "--trials", "1", "--steps", "50",
    ]);
    ok(&out);
    let report = last_json(&out);
    assert_eq!(report["terrains"], 1);
    assert_eq!(report["per_terrain"][0]["name"], "train-00");
    assert_eq!(report["trained_on"]["run"], "smoke");
    // The run's result, written atomically beside its checkpoints.
    let result: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("models/smoke/result.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(result["final_estimate"], json["final_estimate"]);
    std::fs::remove_dir_all(&dir).ok();
}
