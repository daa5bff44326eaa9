//! Bad input refused before any work, with a clear error: changed configs on resume,
//! invalid settings, unwritable outputs and corrupt checkpoints.

use super::*;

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
    assert_eq!(names.len(), 28, "{names:?}");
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
        let algorithm = if name.contains("-mdgps") {
            "mdgps"
        } else {
            "importance"
        };
        assert_eq!(json["algorithm"], algorithm, "{name}");
    }
    let missing = dir.join("missing.bpk");
    let out = eval(&[
        "--model",
        missing.to_str().unwrap(),
        "--trials",
        "1",
        "--steps",
        "10",
    ]);
    // The missing checkpoint itself is named, not the `policy.json` beside it.
    fails_with(
        &out,
        &format!("cannot read the checkpoint {}", missing.display()),
    );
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
