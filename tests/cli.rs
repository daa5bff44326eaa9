//! The command-line programs end to end: their JSON summaries and their errors.

use std::process::Command;

mod common;

fn demo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_demo"))
        .args(args)
        .output()
        .unwrap()
}

fn last_json(out: &std::process::Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().expect("some output");
    serde_json::from_str(last).unwrap_or_else(|e| panic!("last line is not JSON ({e}): {last}"))
}

#[test]
fn demo_prints_a_table_then_a_json_summary_and_renders() {
    let dir = std::env::temp_dir().join(format!("demo-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("rollout.png");
    let out = demo(&[
        "--terrain",
        "train-00",
        "--trials",
        "2",
        "--steps",
        "150",
        "--render",
        png.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("train-00"), "{stdout}");
    let json = last_json(&out);
    assert_eq!(json["trials"], 2);
    assert_eq!(json["feature_dim"], 30);
    assert_eq!(json["steps"], 150);
    assert_eq!(json["control_dt"], 0.01);
    // The same two trials run here, one by one, through the library: the binary's
    // success rate and mean return are theirs exactly.
    let terrain = std::sync::Arc::new(gps_biped::terrain::resolve("train-00").unwrap());
    let gait = gps_biped::simbicon::Gait::committed().unwrap();
    let rollout = gps_biped::rollout::RolloutConfig {
        steps: 150,
        ..Default::default()
    };
    let trials: Vec<_> = (0..2)
        .map(|k| {
            gps_biped::rollout::run_trial(
                &terrain,
                &gps_biped::simulator::SimConfig::default(),
                &mut gps_biped::simbicon::Simbicon::new(gait, terrain.clone()),
                &rollout,
                gps_biped::seeds::evaluation_trial(0, "train-00", k),
            )
            .unwrap()
        })
        .collect();
    let walked = trials.iter().filter(|t| t.outcome.success).count();
    assert_eq!(json["success_rate"].as_f64().unwrap(), walked as f64 / 2.0);
    let mean_return = trials.iter().map(|t| t.total_reward()).sum::<f64>() / 2.0;
    assert_eq!(json["mean_return"].as_f64().unwrap(), mean_return);
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn demo_on_a_generated_terrain_is_reproducible() {
    let args = ["--terrain-seed", "77", "--trials", "1", "--steps", "100"];
    let (a, b) = (demo(&args), demo(&args));
    assert!(a.status.success());
    assert_eq!(last_json(&a), last_json(&b));
}

#[test]
fn unknown_terrain_and_bad_terrain_file_fail_clearly() {
    let out = demo(&["--terrain", "train-99"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unknown terrain 'train-99'"), "{err}");

    let dir = std::env::temp_dir().join(format!("demo-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.json");
    std::fs::write(&bad, r#"{"name": "bad", "seed": 0, "run_up": 1.0, "segments": [{"length": 2.0, "slope_deg": 0.0}]}"#).unwrap();
    let out = demo(&["--terrain", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("breaks the terrain rules") && err.contains("2 m long"),
        "{err}"
    );

    let out = demo(&["--terrain", dir.join("missing.json").to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read terrain file"));

    let out = demo(&[
        "--terrain",
        "train-00",
        "--render",
        dir.join("x.bmp").to_str().unwrap(),
        "--steps",
        "10",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains(".png, .svg or .gif"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn committed_terrains_obey_the_rules() {
    use gps_biped::terrain::{self, TerrainSet};
    let all = terrain::load_set(TerrainSet::All).unwrap();
    assert_eq!(all.len(), 30);
    for t in &all {
        // Loading checks the segment and slope rules.
        assert_eq!(t.seed, terrain::fixed_seed(&t.name).unwrap());
        assert!(t.end_x() > 10.0, "{} is long enough for a trial", t.name);
        assert!(
            t.segments.iter().any(|s| s.slope_deg != 0.0),
            "{} is rough",
            t.name
        );
    }
}

#[test]
fn on_simbicon_itself_the_guiding_samples_walk_where_on_its_linearization_they_fall() {
    // train-08 over 250 steps: by then the samples' touchdowns have drifted from the
    // demonstration's under motor noise. A law on SIMBICON's feedback linearized in time
    // keeps the old stance's feedback and most samples fall; on SIMBICON itself, its
    // machine switching on each sample, they walk as often as SIMBICON does.
    let dir = std::env::temp_dir().join(format!("ddp-base-{}", std::process::id()));
    let run = |base: &str| {
        let out = Command::new(env!("CARGO_BIN_EXE_ddp"))
            .args([
                "--terrain",
                "train-08",
                "--steps",
                "250",
                "--iterations",
                "1",
            ])
            .args(["--samples", "16", "--robust-trials", "8", "--base", base])
            .args(["--cache-dir", dir.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        last_json(&out)
    };
    let on_simbicon = run("demonstrator");
    assert_eq!(on_simbicon["base"], "demonstrator");
    let rate = on_simbicon["sample_success_rate"].as_f64().unwrap();
    assert!(
        rate >= on_simbicon["demo_sample_success_rate"].as_f64().unwrap() - 1.0 / 16.0,
        "{on_simbicon}"
    );
    assert!(rate >= 0.9, "{on_simbicon}");
    let linearized = run("linearized");
    assert!(
        linearized["sample_success_rate"].as_f64().unwrap() < 0.75,
        "this case should be one where the linearized base's samples fall: {linearized}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn ddp_samples_beat_the_demonstrator_under_noise_it_never_scored_with() {
    // On SIMBICON's linearized feedback, over 80 steps (too short for the samples'
    // timing to drift from the demonstration's), DDP has a smooth closed loop to work on.
    let dir = std::env::temp_dir().join(format!("ddp-cli-{}", std::process::id()));
    let run_ddp = || {
        Command::new(env!("CARGO_BIN_EXE_ddp"))
            .args([
                "--terrain",
                "train-03",
                "--steps",
                "80",
                "--iterations",
                "2",
                "--base",
                "linearized",
            ])
            .args(["--samples", "8", "--cache-dir", dir.to_str().unwrap()])
            .output()
            .unwrap()
    };
    let out = run_ddp();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json = last_json(&out);
    for key in [
        "terrain",
        "demo_return",
        "ddp_return",
        "iterations",
        "samples",
        "sample_success_rate",
        "sample_mean_return",
        "seconds_per_iteration",
    ] {
        assert!(!json[key].is_null(), "{key} missing: {json}");
    }
    // The line search only guarantees DDP beats the demonstration on its own scoring
    // noise. Out of sample: the distribution's 8 samples and SIMBICON, each driven
    // through the same 8 fresh motor-noise draws, scored by the rollout's own reward.
    let (demo, ddp) = (
        json["demo_sample_mean_return"].as_f64().unwrap(),
        json["sample_mean_return"].as_f64().unwrap(),
    );
    assert!(
        ddp > demo + 0.2 * demo.abs(),
        "DDP's samples should clearly beat SIMBICON under the same held-out noise: {ddp} vs {demo}"
    );
    assert!(
        json["sample_success_rate"].as_f64().unwrap()
            >= json["demo_sample_success_rate"].as_f64().unwrap()
    );
    assert_eq!(json["cached"], false);
    // Its cost in simulation: at least the demonstration and one linearization by central
    // differences (two steps per state and action dimension at each of the 80 steps).
    let steps = json["simulator_steps"]
        .as_u64()
        .expect("simulator_steps counted");
    let one_linearization = 80 * 2 * (18 + 6);
    assert!(steps >= 80 + one_linearization, "{steps} simulator steps");
    // The second run finds the distribution in the cache and reproduces the result.
    let json2 = last_json(&run_ddp());
    assert_eq!(json2["cached"], true);
    assert!(
        json2["simulator_steps"].is_null(),
        "a cached DDP simulates nothing"
    );
    assert_eq!(json2["ddp_return"], json["ddp_return"]);
    assert_eq!(json2["sample_mean_return"], json["sample_mean_return"]);
    std::fs::remove_dir_all(&dir).ok();
}

fn eval(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_eval"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn the_committed_deep50_walks_exactly_its_published_test_trials() {
    // The reference model `models/reference/deep50` (48 / 50 on the test terrains), evaluated by
    // the paper's protocol with the fixed evaluation seeds.
    let out = eval(&[
        "--model",
        "models/reference/deep50/best.bpk",
        "--set",
        "test",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json = last_json(&out);
    let successes: Vec<u64> = json["per_terrain"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["successes"].as_u64().unwrap())
        .collect();
    assert_eq!(successes, [4, 5, 5, 5, 5, 5, 4, 5, 5, 5]);
    assert_eq!(json["success_rate"], 0.96);
    // What the evaluation was, and each failure's reason and time.
    assert_eq!(json["seed"], 0);
    assert_eq!(json["motor_noise"], 10.0);
    assert_eq!(json["steps"], 700);
    let failure = &json["per_terrain"][0]["failures"][0];
    assert_eq!(failure["reason"], "no_progress");
    assert_eq!(failure["step"], 640);
    assert!((failure["time"].as_f64().unwrap() - 6.4).abs() < 1e-9);
    assert_eq!(
        json["trained_on"]["train_terrains"]
            .as_array()
            .unwrap()
            .len(),
        10
    );
}

#[test]
fn no_committed_model_lies_where_a_committed_config_writes() {
    let committed = Command::new("git")
        .args(["ls-files", "models"])
        .output()
        .expect("git lists the committed models");
    assert!(committed.status.success());
    let files = String::from_utf8_lossy(&committed.stdout).into_owned();
    let model_dirs: std::collections::BTreeSet<std::path::PathBuf> = files
        .lines()
        .filter(|f| f.ends_with(".bpk"))
        .map(|f| std::path::Path::new(f).parent().unwrap().to_path_buf())
        .collect();
    assert!(model_dirs.contains(std::path::Path::new("models/reference/deep50")));
    let mut configs = 0;
    for entry in std::fs::read_dir("experiments").unwrap().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !name.ends_with(".toml") || name.starts_with("simbicon") {
            continue;
        }
        let (config, _) =
            gps_biped::gps::TrainConfig::load(entry.path().to_str().unwrap()).unwrap();
        let target = config.models_dir.join(&config.name);
        for dir in &model_dirs {
            assert!(
                !dir.starts_with(&target) && !target.starts_with(dir),
                "{name} writes to {} where the committed model {} lies",
                target.display(),
                dir.display()
            );
        }
        configs += 1;
    }
    assert!(configs >= 13, "{configs}");
}

#[test]
fn the_data_directory_is_found_at_run_time_and_its_absence_is_explained() {
    let elsewhere = std::env::temp_dir().join(format!("gps-data-{}", std::process::id()));
    std::fs::create_dir_all(&elsewhere).unwrap();
    let data = std::env::current_dir().unwrap().join("experiments");
    let run = |extra: &[&str], env: Option<&std::path::Path>| {
        let mut command = Command::new(env!("CARGO_BIN_EXE_demo"));
        command
            .current_dir(&elsewhere)
            .args(["--terrain", "train-00", "--trials", "1", "--steps", "20"])
            .args(extra)
            .env_remove("GPS_BIPED_DATA_DIR");
        if let Some(dir) = env {
            command.env("GPS_BIPED_DATA_DIR", dir);
        }
        command.output().unwrap()
    };
    let out = run(&[], None);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("looked in") && stderr.contains(elsewhere.to_str().unwrap()),
        "{stderr}"
    );
    let out = run(&["--data-dir", data.to_str().unwrap()], None);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = run(&[], Some(&data));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = run(&["--data-dir", elsewhere.to_str().unwrap()], None);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a data directory"));
    std::fs::remove_dir_all(&elsewhere).ok();
}

/// The RGBA pixels of every frame of a GIF, with its size.
fn gif_frames(path: &std::path::Path) -> (Vec<Vec<u8>>, u16, u16) {
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options
        .read_info(std::fs::File::open(path).unwrap())
        .unwrap();
    let (w, h) = (decoder.width(), decoder.height());
    let mut frames = Vec::new();
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        assert_eq!((frame.width, frame.height), (w, h), "full frames");
        frames.push(frame.buffer.to_vec());
    }
    (frames, w, h)
}

#[test]
fn eval_animates_a_trial_as_a_gif_in_which_the_walker_moves() {
    let dir = std::env::temp_dir().join(format!("gif-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let gif = dir.join("walk.gif");
    let out = eval(&[
        "--model",
        "models/reference/deep50/best.bpk",
        "--terrain",
        "test-03",
        "--render",
        gif.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::metadata(&gif).unwrap().len();
    assert!(bytes < 5_000_000, "{bytes} bytes");
    let (frames, w, h) = gif_frames(&gif);
    // 7 s at 20 frames a second, and the last state.
    assert!(frames.len() >= 100, "{} frames", frames.len());
    assert_eq!((w, h), (480, 300));
    // The left leg's blue: where its pixels are in two frames half a second apart.
    let blue = |f: &Vec<u8>| -> Vec<usize> {
        (0..(w as usize * h as usize))
            .filter(|&i| {
                let p = &f[4 * i..4 * i + 3];
                (p[0] as i32 - 30).abs() < 40 && (p[1] as i32 - 70).abs() < 40 && p[2] > 120
            })
            .collect()
    };
    let (a, b) = (blue(&frames[40]), blue(&frames[50]));
    assert!(a.len() > 20 && b.len() > 20, "{} {}", a.len(), b.len());
    let moved = a.iter().filter(|i| !b.contains(i)).count();
    assert!(
        moved > a.len() / 4,
        "{moved} of {} blue pixels moved",
        a.len()
    );
    // Bad pictures are refused before any work, with the reason.
    let refused = |render: &str, extra: &[&str], needle: &str| {
        let mut args = vec![
            "--model",
            "models/reference/deep50/best.bpk",
            "--terrain",
            "test-03",
            "--steps",
            "20",
            "--render",
            render,
        ];
        args.extend_from_slice(extra);
        let out = eval(&args);
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(needle), "{stderr}");
    };
    refused("walk.bmp", &[], ".png, .svg or .gif");
    refused("/no/such/dir/walk.gif", &[], "does not exist");
    let ok = gif.to_str().unwrap();
    refused(
        ok,
        &["--render-terrain", "test-09"],
        "not among the evaluated terrains",
    );
    refused(ok, &["--render-trial", "5"], "only 5 trials");
    refused(ok, &["--render-speed", "0"], "positive");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_inputs_are_refused_before_any_work_and_change_no_file() {
    let dir = std::env::temp_dir().join(format!("bad-inputs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let gif = dir.join("walk.gif");
    std::fs::write(&gif, b"an earlier picture").unwrap();
    let gif = gif.to_str().unwrap();
    let before = common::snapshot_files(&dir);
    let model = "models/reference/deep50/best.bpk";
    let run = |program: &str, args: &[&str]| {
        Command::new(program)
            .args(args)
            .current_dir(&dir)
            .env(
                "GPS_BIPED_DATA_DIR",
                env!("CARGO_MANIFEST_DIR").to_owned() + "/experiments",
            )
            .output()
            .unwrap()
    };
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(model);
    let model = model.to_str().unwrap();
    let (eval, demo, ddp) = (
        env!("CARGO_BIN_EXE_eval"),
        env!("CARGO_BIN_EXE_demo"),
        env!("CARGO_BIN_EXE_ddp"),
    );
    for (program, args, needle) in [
        (
            eval,
            vec!["--model", model, "--steps", "0"],
            "control steps",
        ),
        (
            eval,
            vec!["--model", model, "--steps", "100001"],
            "control steps",
        ),
        (
            eval,
            vec!["--model", model, "--trials", "0"],
            "trials per terrain",
        ),
        (
            eval,
            vec!["--model", model, "--trials", "1001"],
            "trials per terrain",
        ),
        (
            eval,
            vec![
                "--model",
                model,
                "--terrain",
                "test-03",
                "--render",
                gif,
                "--render-terrain",
                "test-09",
            ],
            "not among the evaluated terrains",
        ),
        (demo, vec!["--steps", "0"], "control steps"),
        (demo, vec!["--trials", "0"], "trials per terrain"),
        (
            demo,
            vec![
                "--terrain",
                "train-00",
                "--render",
                gif,
                "--render-terrain",
                "val-00",
            ],
            "not among the evaluated terrains",
        ),
        (ddp, vec!["--steps", "0"], "control steps"),
        (ddp, vec!["--temperature", "0"], "ddp.temperature"),
        (ddp, vec!["--temperature=-1e-3"], "ddp.temperature"),
        (ddp, vec!["--kl-rounds", "1"], "at least 2 rounds"),
        (
            ddp,
            vec!["--kl-rounds", "3", "--kl-samples", "1"],
            "at least 2 samples",
        ),
        (
            ddp,
            vec!["--kl-rounds", "3", "--kl-epsilon", "0"],
            "epsilon must be positive",
        ),
    ] {
        let out = run(program, &args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        // Refused before any trial or DDP iteration: nothing was printed.
        assert!(
            out.stdout.is_empty(),
            "{args:?} printed {}",
            String::from_utf8_lossy(&out.stdout)
        );
        assert_eq!(
            common::snapshot_files(&dir),
            before,
            "{args:?} changed a file"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}
