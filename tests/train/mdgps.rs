//! Mirror-descent GPS through `train` (`gps.algorithm = "mdgps"`), on 50-step trials:
//! short enough that θ⁰ walks them, so every iteration's C-step and S-step run.

use super::*;
use crate::recipes::each_kill_resumes_to;

/// The smoke config on 50-step trials under `dir`, as a three-iteration MDGPS run of 4
/// samples per iteration with the step rule and the simulator's check of each step, or (`mdgps` false) as the paper's GPS with
/// the same θ⁰.
fn short_config(dir: &Path, mdgps: bool) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let config = smoke_config(dir, "");
    let mut text = std::fs::read_to_string(&config)
        .unwrap()
        .replace("steps = 200\n", "steps = 50\n");
    if mdgps {
        text = text.replace("[gps]\n", "[gps]\nalgorithm = \"mdgps\"\n")
            + "\n[mdgps]\nsamples = 4\nstep_rule = true\nverify = true\n";
    }
    std::fs::write(&config, text).unwrap();
    config
}

/// θ⁰'s weights and normalization.
fn initialization(models: &Path) -> Vec<f64> {
    let device = burn::tensor::Device::flex();
    let policy = gps_biped::policy::Policy::load(&models.join("init.bpk"), &device).unwrap();
    let mut values: Vec<f64> = policy.net.flat_parameters();
    values.extend(&policy.normalization.feature_mean);
    values
}

#[test]
fn mdgps_starts_from_the_papers_theta0_steps_within_its_bound_and_a_killed_run_resumes_to_the_same_result()
 {
    let base = scratch("mdgps");
    // The paper's GPS on the same config first: it fills the DDP cache and fits θ⁰.
    let cache = base.join("cache");
    let twin = base.join("twin");
    let mut twin_args = config_and_cache(&short_config(&twin, false), &cache);
    twin_args.extend(["--iterations".into(), "1".into()]);
    let out = train(&strs(&twin_args));
    ok(&out);
    assert_eq!(last_json(&out)["algorithm"], "importance");
    // Each MDGPS run gets DDP from a copy of that cache and fits θ⁰ itself.
    let cache_for = |run: &str| {
        let copy = base.join(format!("cache-{run}"));
        copy_without_fits(&cache, &copy);
        copy
    };

    let whole = base.join("whole");
    let args = config_and_cache(&short_config(&whole, true), &cache_for("whole"));
    let (points, json) = kill_points(&strs(&args));
    let models = whole.join("models/smoke");
    let expected = outcome(&json, &models);
    assert_eq!(json["algorithm"], "mdgps", "{json}");
    assert_eq!(json["iterations"], 3, "{json}");
    // 3 iterations × 1 terrain × 4 samples, and as many for the checks of the steps.
    assert_eq!(json["on_policy_samples"], 24, "{json}");
    // Both searches start from the same network: a pair of runs compares them alone.
    assert_eq!(
        initialization(&models),
        initialization(&twin.join("models/smoke"))
    );

    // Every iteration's C-step ran on the terrain, and met its KL bound (times the step
    // rule's multiplier); the S-step lowered its regression loss.
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(models.join("state.json")).unwrap()).unwrap();
    let metrics = state["metrics"].as_array().unwrap();
    assert_eq!(metrics.len(), 4, "θ⁰ and three iterations");
    // The bound a C-step solved at: the one the iteration before left (the guard and the
    // check halve it after the step), from [mdgps]'s default.
    let mut bound = 0.01;
    for m in &metrics[1..] {
        let v = &m["values"];
        let value = |key: &str| v[key].as_f64().unwrap_or_else(|| panic!("{key} in {v}"));
        assert_eq!(value("mdgps/terrains_stepped"), 1.0, "{v}");
        let (kl, epsilon) = (
            value("mdgps/kl"),
            bound * value("mdgps/multiplier/train-00"),
        );
        bound = value("mdgps/epsilon");
        assert!(kl > 0.5 * epsilon && kl < 1.5 * epsilon, "{v}");
        assert!(
            value("mdgps/s_step_final_loss") < value("mdgps/s_step_initial_loss"),
            "{v}"
        );
        assert_eq!(value("mdgps/simulator_steps"), 2.0 * 4.0 * 50.0, "{v}");
        assert!((0.0..=1.0).contains(&value("mdgps/check_walked")), "{v}");
        // The step rule's multiplier: 1 until a step has been judged, within its bounds.
        let multiplier = value("mdgps/multiplier/train-00");
        assert!((0.5..=3.0).contains(&multiplier), "{v}");
    }
    // A step the check rejected leaves θ the policy before it.
    let policies = state["mdgps"]["policies"].as_array().unwrap();
    for (k, m) in metrics[1..].iter().enumerate() {
        if m["values"]["mdgps/rejected"] == 1.0 {
            let before = if k == 0 {
                "init".into()
            } else {
                policies[k - 1].clone()
            };
            assert_eq!(policies[k], before, "{policies:?}");
        }
    }
    assert_eq!(metrics[1]["values"]["mdgps/multiplier/train-00"], 1.0);
    assert_eq!(metrics[2]["values"]["mdgps/multiplier/train-00"], 1.0);
    // The curves: in TensorBoard and in the picture.
    let scalars = read_scalars(&event_file(&whole.join("runs/smoke")));
    let kl_steps: Vec<i64> = scalars
        .iter()
        .filter(|s| s.1 == "mdgps/kl")
        .map(|s| s.0)
        .collect();
    assert_eq!(kl_steps, [1, 2, 3]);
    assert!(whole.join("runs/smoke/curves.png").is_file());

    // Killed between an iteration's C-step and its S-step, and in the last commit.
    let instants = [
        nth_point(&points, "mdgps S-step", 0.5),
        nth_point(&points, "write state.json: before the rename", 1.0),
    ];
    each_kill_resumes_to(&base, &instants, &expected, |dir, name| {
        config_and_cache(&short_config(dir, true), &cache_for(name))
    });
    std::fs::remove_dir_all(&base).ok();
}
