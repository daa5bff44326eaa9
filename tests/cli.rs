//! The command-line programs end to end: their JSON summaries and their errors.

use std::process::Command;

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
    let rate = json["success_rate"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&rate));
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
        dir.join("x.gif").to_str().unwrap(),
        "--steps",
        "10",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains(".png or .svg"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn committed_terrains_obey_the_rules() {
    use gps_biped::terrain::{self, TerrainSet};
    let all = terrain::load_set(TerrainSet::All).unwrap();
    assert_eq!(all.len(), 20);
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
fn ddp_improves_on_the_demonstration_and_reports_json() {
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
            ])
            .args(["--samples", "4", "--cache-dir", dir.to_str().unwrap()])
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
    let (demo, ddp) = (
        json["demo_return"].as_f64().unwrap(),
        json["ddp_return"].as_f64().unwrap(),
    );
    assert!(
        ddp >= demo,
        "DDP never makes the demonstration worse: {ddp} vs {demo}"
    );
    assert_eq!(json["cached"], false);
    // The second run finds the distribution in the cache and reproduces the result.
    let json2 = last_json(&run_ddp());
    assert_eq!(json2["cached"], true);
    assert_eq!(json2["ddp_return"], json["ddp_return"]);
    assert_eq!(json2["sample_mean_return"], json["sample_mean_return"]);
    std::fs::remove_dir_all(&dir).ok();
}
