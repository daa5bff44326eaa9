//! The recipe's options beyond the default, each run and killed: adaptive guiding
//! samples, the curriculum, dropout, DAgger's rounds and the own-success rule.

use super::*;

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
    assert_eq!(
        resumed_outcome(&args, &killed.join("models/smoke")),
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
    // Each run on its own copy of the reference's cache, so that each fits θ⁰ and its
    // kill points are numbered as the listing run's.
    let cache_for = |run: &str| {
        let cache = base.join(format!("cache-{run}"));
        copy_without_fits(&reference().cache, &cache);
        cache
    };
    let whole = base.join("whole");
    let (points, json) = kill_points(&strs(&future_work_args(&whole, &cache_for("whole"))));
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
    each_kill_resumes_to(&base, &instants, &expected, |dir, run| {
        future_work_args(dir, &cache_for(run))
    });
    std::fs::remove_dir_all(&base).ok();
}

/// Kills the run that `args(dir, name)` starts at each of `instants` (each in a
/// directory of its own under `base`), resumes it, and checks that it ends as `expected`.
pub(crate) fn each_kill_resumes_to(
    base: &Path,
    instants: &[usize],
    expected: &serde_json::Value,
    args: impl Fn(&Path, &str) -> Vec<String>,
) {
    for (i, &n) in instants.iter().enumerate() {
        let name = format!("kill-{i}");
        let dir = base.join(&name);
        let args = args(&dir, &name);
        let line = kill_at(&strs(&args), n);
        assert_eq!(
            &resumed_outcome(&args, &dir.join("models/smoke")),
            expected,
            "killed at {line}"
        );
    }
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
        let mut values = policy.net.flat_parameters();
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
    // compares are checked against hand-computed ones in `gps::tests`, and a rejection
    // by the rule itself, of a better estimate that walks less, in `gps::iteration`'s.)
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

#[test]
fn the_failure_aware_recipe_killed_and_resumed_ends_as_the_uninterrupted_run() {
    // The adopted return (`[reward] failure_aware = true`, as the recipe configs
    // `deep50-failure-aware.toml` and `rnn50-failure-aware.toml` set it): its run state
    // and logs resume like the paper's.
    let base = scratch("failure-aware");
    let cache_for = |run: &str| {
        let cache = base.join(format!("cache-{run}"));
        copy_without_fits(&reference().cache, &cache);
        cache
    };
    let args_for = |dir: &Path, cache: &Path| {
        std::fs::create_dir_all(dir).unwrap();
        let config = smoke_config(dir, "");
        let text = std::fs::read_to_string(&config).unwrap() + "\n[reward]\nfailure_aware = true\n";
        std::fs::write(&config, text).unwrap();
        config_and_cache(&config, cache)
    };
    let whole = base.join("whole");
    let (points, json) = kill_points(&strs(&args_for(&whole, &cache_for("whole"))));
    let expected = outcome(&json, &whole.join("models/smoke"));
    // The run state records the return it ran under (a resume under another refuses).
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(whole.join("models/smoke/state.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        state["config"]["reward"]["failure_aware"], true,
        "{}",
        state["config"]
    );
    // One instant, to keep the suite short: inside an iteration's on-policy sampling,
    // after Φ (with its absorbed weights) was optimized and before the state commits.
    let instants = [nth_point(&points, "sampling", 0.5)];
    each_kill_resumes_to(&base, &instants, &expected, |dir, run| {
        args_for(dir, &cache_for(run))
    });
    std::fs::remove_dir_all(&base).ok();
}
