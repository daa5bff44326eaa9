//! `grid` end to end at smoke scale: bad grid files fail before any training, a grid
//! killed in the middle of a cell and run again reports exactly what an uninterrupted
//! grid reports, a fresh clone's grid picks up where its committed record stopped, a
//! reported checkpoint re-evaluates to its recorded success, and so do three cells of
//! the committed paper grid.

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{fails_with, ok, repo};

fn scratch(name: &str) -> PathBuf {
    common::scratch("grid", name)
}

/// `grid` run from the repository (so the DDP cache is the one the other tests fill).
fn grid(args: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_grid"));
    cmd.current_dir(repo()).args(args);
    cmd
}

fn output(mut cmd: impl std::borrow::BorrowMut<Command>) -> Output {
    cmd.borrow_mut().output().unwrap()
}

/// `grid report` of the smoke grid in `root` to `out`.
fn report(root: &str, out: &Path) {
    ok(&output(grid(&[
        "report",
        SMOKE,
        "--root",
        root,
        "--out",
        out.to_str().unwrap(),
    ])));
}

/// `eval --model <model> --set <set>`'s JSON summary (its last line).
fn eval(model: &Path, set: &str) -> serde_json::Value {
    let out = output(
        Command::new(env!("CARGO_BIN_EXE_eval"))
            .current_dir(repo())
            .args(["--model", model.to_str().unwrap(), "--set", set]),
    );
    ok(&out);
    let stdout = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(stdout.lines().last().unwrap()).unwrap()
}

const SMOKE: &str = "experiments/grids/smoke.toml";

fn json_file(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn a_cell_process_whose_index_names_another_cell_is_refused() {
    // `grid run` passes each cell process the id its index named when it started; a grid
    // file edited since then is refused, not trained under another cell's name.
    let dir = scratch("cell-id");
    let root = dir.join("root");
    let out = output(grid(&[
        "run",
        SMOKE,
        "--root",
        root.to_str().unwrap(),
        "--task-index",
        "1",
        "--cell-id",
        "smoke-t1-s0",
    ]));
    fails_with(&out, "cell 1 is now smoke-t1-s1, not smoke-t1-s0");
    assert!(!root.join("smoke-t1-s1").exists(), "nothing is started");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_grids_fail_before_any_training() {
    let dir = scratch("bad");
    let write = |name: &str, text: &str| -> String {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let root = dir.join("root");
    let root_s = root.to_str().unwrap();
    let cases = [
        (
            write(
                "unknown.toml",
                "[[cells]]\nconfigs = [\"nosuch\"]\ntrain_terrains = [1]\nseeds = [0]\n",
            ),
            "nosuch",
        ),
        (
            write(
                "dup.toml",
                "[[cells]]\nconfigs = [\"smoke\"]\ntrain_terrains = [1]\nseeds = [0, 1]\n[[cells]]\nconfigs = [\"smoke\"]\ntrain_terrains = [1]\nseeds = [1]\n",
            ),
            "duplicate cell smoke-t1-s1",
        ),
        (
            write(
                "key.toml",
                "[[cells]]\nconfigs = [\"smoke\"]\ntrain_terrains = [1]\nseeds = [0]\nsede = 3\n",
            ),
            "sede",
        ),
        (
            write(
                "override.toml",
                "overrides = { \"gps.nosuch\" = 1 }\n[[cells]]\nconfigs = [\"smoke\"]\ntrain_terrains = [1]\nseeds = [0]\n",
            ),
            "nosuch",
        ),
        (
            write(
                "terrains.toml",
                "[[cells]]\nconfigs = [\"smoke\"]\ntrain_terrains = [11]\nseeds = [0]\n",
            ),
            "between 1 and 10",
        ),
    ];
    for (file, text) in &cases {
        fails_with(&output(grid(&["run", file, "--root", root_s])), text);
    }
    // No cell was ever started.
    let entries = std::fs::read_dir(&root).map(|d| d.count()).unwrap_or(0);
    assert_eq!(entries, 0, "a bad grid left cells behind");
    // An output directory that cannot exist: below a plain file.
    let file = dir.join("plain");
    std::fs::write(&file, b"").unwrap();
    let below = file.join("grid");
    fails_with(
        &output(grid(&["run", SMOKE, "--root", below.to_str().unwrap()])),
        "cannot create the grid directory",
    );
    fails_with(
        &output(grid(&["run", SMOKE, "--root", root_s, "--task-index", "4"])),
        "out of range",
    );
}

#[test]
fn a_cell_trained_with_another_config_is_stale_not_skipped_resumed_or_reported() {
    let dir = scratch("stale");
    let root = dir.join("root");
    let root_s = root.to_str().unwrap();
    let write = |name: &str, iterations: usize| -> String {
        let p = dir.join(name);
        std::fs::write(
            &p,
            format!(
                "overrides = {{ \"gps.iterations\" = {iterations}, \"init_optimizer.iterations\" = 100 }}\n[[cells]]\nconfigs = [\"smoke\"]\ntrain_terrains = [1]\nseeds = [0]\n"
            ),
        )
        .unwrap();
        p.to_str().unwrap().to_string()
    };
    let (ran, changed) = (write("ran.toml", 1), write("changed.toml", 2));
    ok(&output(grid(&["run", &ran, "--root", root_s])));
    let result = root.join("smoke-t1-s0/result.json");
    let recorded = std::fs::read(&result).unwrap();

    // The same cell, now with two GPS iterations: listed stale with the key, and
    // neither run, resumed nor reported; its result is untouched.
    let list = output(grid(&["list", &changed, "--root", root_s]));
    ok(&list);
    let text = String::from_utf8_lossy(&list.stdout);
    assert!(
        text.contains("stale: ran with another gps.iterations"),
        "{text}"
    );
    let scripts = dir.join("slurm");
    for args in [
        vec![
            "slurm",
            changed.as_str(),
            "--root",
            root_s,
            "--out",
            scripts.to_str().unwrap(),
        ],
        vec!["run", changed.as_str(), "--root", root_s],
        vec![
            "run",
            changed.as_str(),
            "--root",
            root_s,
            "--task-index",
            "0",
        ],
    ] {
        fails_with(&output(grid(&args)), "ran with another config");
    }
    let out = dir.join("report");
    fails_with(
        &output(grid(&[
            "report",
            &changed,
            "--root",
            root_s,
            "--out",
            out.to_str().unwrap(),
        ])),
        "smoke-t1-s0 (gps.iterations)",
    );
    assert_eq!(std::fs::read(&result).unwrap(), recorded);
    assert!(!out.exists(), "a refused report wrote {}", out.display());
    assert!(
        !scripts.exists(),
        "a refused slurm wrote {}",
        scripts.display()
    );

    // Moved elsewhere, the cell is what it was: where it lives is not its recipe.
    let moved = dir.join("moved");
    std::fs::rename(&root, &moved).unwrap();
    let list = output(grid(&["list", &ran, "--root", moved.to_str().unwrap()]));
    ok(&list);
    assert!(String::from_utf8_lossy(&list.stdout).contains("done:"));
}

#[test]
fn a_fresh_clone_picks_up_the_grid_where_its_committed_record_stopped() {
    let dir = scratch("record");
    let (first, fresh, record) = (dir.join("first"), dir.join("fresh"), dir.join("record"));
    let (first_s, fresh_s, record_s) = (
        first.to_str().unwrap(),
        fresh.to_str().unwrap(),
        record.to_str().unwrap(),
    );
    // A sitting trains two cells and reports them into the record (no --out: there).
    for i in ["0", "1"] {
        ok(&output(grid(&[
            "run",
            SMOKE,
            "--root",
            first_s,
            "--record",
            record_s,
            "--task-index",
            i,
        ])));
    }
    ok(&output(grid(&[
        "report", SMOKE, "--root", first_s, "--record", record_s,
    ])));
    let recorded: serde_json::Value = json_file(&record.join("results.json"));
    assert_eq!(recorded["cells_finished"], 2);
    for id in ["smoke-t1-s0", "smoke-t1-s1"] {
        for file in ["result.json", "config.toml", "best.bpk", "policy.json"] {
            assert!(
                record.join("cells").join(id).join(file).is_file(),
                "{id}/{file}"
            );
        }
        // The run's metrics come along, byte for byte (the weight shares are read from
        // them once the run directories are gone).
        let logged = first.join(id).join("runs").join(id).join("metrics.jsonl");
        assert_eq!(
            std::fs::read(record.join("cells").join(id).join("metrics.jsonl")).unwrap(),
            std::fs::read(&logged).unwrap(),
            "{id}"
        );
    }

    // A fresh clone has the record and no run directories: the recorded cells are
    // finished, only the other two are trained, and the report holds all four, the
    // recorded two exactly as recorded.
    let list = output(grid(&[
        "list", SMOKE, "--root", fresh_s, "--record", record_s,
    ]));
    ok(&list);
    let text = String::from_utf8_lossy(&list.stdout);
    assert_eq!(text.matches("(recorded)").count(), 2, "{text}");
    assert_eq!(text.matches(" new").count(), 2, "{text}");
    // What is left, at the finished cells' mean time: their own lines' seconds (each
    // rounded to the second) give the mean to within one.
    let seconds: Vec<f64> = text
        .lines()
        .filter(|l| l.contains("done: "))
        .map(|l| {
            let s = l.rsplit(", ").next().unwrap();
            s.trim_end_matches(" s (recorded)").parse().unwrap()
        })
        .collect();
    let listed_mean = seconds.iter().sum::<f64>() / seconds.len() as f64;
    let summary = text
        .lines()
        .find(|l| l.starts_with("2 of 4 cells done; 2 to go, about "))
        .unwrap_or_else(|| panic!("no summary in {text}"));
    let mean = summary
        .split_once("(2 × ")
        .and_then(|(_, s)| s.strip_suffix(" s, the finished cells' mean)"))
        .unwrap_or_else(|| panic!("summary: {summary}"));
    let mean: f64 = mean.parse().unwrap();
    assert!(
        (mean - listed_mean).abs() <= 1.0,
        "{summary} against {seconds:?}"
    );
    let hours = format!("about {:.1} hours of one worker", 2.0 * mean / 3600.0);
    assert!(summary.contains(&hours), "{summary}");
    let run = output(grid(&[
        "run", SMOKE, "--root", fresh_s, "--record", record_s, "--jobs", "2",
    ]));
    ok(&run);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("2 finished, 2 to train"), "{stdout}");
    assert!(
        !fresh.join("smoke-t1-s0").exists(),
        "a recorded cell was trained again"
    );
    ok(&output(grid(&[
        "report", SMOKE, "--root", fresh_s, "--record", record_s,
    ])));
    let now: serde_json::Value = json_file(&record.join("results.json"));
    assert_eq!(now["cells_finished"], 4);
    assert_eq!(now["cells"][0], recorded["cells"][0]);
    assert_eq!(now["cells"][1], recorded["cells"][1]);

    // Under another config the recorded cells are stale: refused, the record untouched.
    let changed = dir.join("changed.toml");
    std::fs::write(
        &changed,
        "overrides = { \"gps.iterations\" = 2, \"init_optimizer.iterations\" = 100 }\n[[cells]]\nconfigs = [\"smoke\"]\ntrain_terrains = [1]\nseeds = [0]\n",
    )
    .unwrap();
    let before = std::fs::read(record.join("results.json")).unwrap();
    let changed_s = changed.to_str().unwrap();
    let empty = dir.join("empty");
    fails_with(
        &output(grid(&[
            "run",
            changed_s,
            "--root",
            empty.to_str().unwrap(),
            "--record",
            record_s,
        ])),
        "smoke-t1-s0 (gps.iterations)",
    );
    assert_eq!(std::fs::read(record.join("results.json")).unwrap(), before);
    // A recorded result without the config it ran with is not taken as finished.
    std::fs::remove_file(record.join("cells/smoke-t1-s0/config.toml")).unwrap();
    let list = output(grid(&[
        "list",
        SMOKE,
        "--root",
        empty.to_str().unwrap(),
        "--record",
        record_s,
    ]));
    ok(&list);
    let text = String::from_utf8_lossy(&list.stdout);
    assert!(text.contains("has no config.toml"), "{text}");

    // A labelled block's variants, paired in the report with the record's cells of the
    // same config and seed (which are not trained again).
    let variants = dir.join("variants.toml");
    std::fs::write(
        &variants,
        format!(
            "baseline = {record_s:?}\n[[cells]]\nlabel = \"wr2\"\nconfigs = [\"smoke\"]\ntrain_terrains = [1]\nseeds = [0, 1]\noverrides = {{ \"gps.wr_initial\" = 2.0 }}\n"
        ),
    )
    .unwrap();
    let (vroot, vout) = (dir.join("variants"), dir.join("variants-report"));
    let list = output(grid(&[
        "list",
        variants.to_str().unwrap(),
        "--root",
        vroot.to_str().unwrap(),
    ]));
    ok(&list);
    let text = String::from_utf8_lossy(&list.stdout);
    assert!(
        text.contains("smoke-wr2-t1-s0") && text.contains("smoke-wr2-t1-s1"),
        "{text}"
    );
    let v = variants.to_str().unwrap();
    ok(&output(grid(&[
        "run",
        v,
        "--root",
        vroot.to_str().unwrap(),
        "--jobs",
        "2",
    ])));
    ok(&output(grid(&[
        "report",
        v,
        "--root",
        vroot.to_str().unwrap(),
        "--out",
        vout.to_str().unwrap(),
    ])));
    let report: serde_json::Value = json_file(&vout.join("results.json"));
    let paired = report["paired"].as_array().unwrap();
    assert_eq!(paired.len(), 2, "{report}");
    for p in paired {
        let seed = p["seed"].as_u64().unwrap();
        let base: serde_json::Value =
            json_file(&record.join(format!("cells/smoke-t1-s{seed}/result.json")));
        assert_eq!(p["baseline"][2], base["test_success"], "{p}");
        assert_eq!(p["method"], "wr2");
    }
    assert_eq!(report["comparison"][0]["overall"]["pairs"], 2, "{report}");
    // The gaps and the spread, from the pairs' own numbers.
    let rate = |p: &serde_json::Value, side: &str, k: usize| p[side][k].as_f64().unwrap();
    let gap = |p: &serde_json::Value| {
        (rate(p, "variant", 0) - rate(p, "variant", 2))
            - (rate(p, "baseline", 0) - rate(p, "baseline", 2))
    };
    let mean_gap = (gap(&paired[0]) + gap(&paired[1])) / 2.0;
    let recorded = &report["comparison"][0]["gap"]["train_minus_test"]["mean"];
    assert!(
        (recorded.as_f64().unwrap() - mean_gap).abs() < 1e-12,
        "{report}"
    );
    // Two seeds: each side's spread is |a − b| / √2.
    let sd =
        |side: &str| (rate(&paired[0], side, 1) - rate(&paired[1], side, 1)).abs() / 2f64.sqrt();
    let spread = &report["comparison"][0]["spread"];
    assert_eq!(spread["networks"], 1, "{report}");
    let recorded = spread["difference"]["val"]["mean"].as_f64().unwrap();
    assert!(
        (recorded - (sd("variant") - sd("baseline"))).abs() < 1e-12,
        "{report}"
    );
    assert_eq!(report["cells"][0]["variant"]["base"], "smoke");
    let table = std::fs::read_to_string(vout.join("comparison.md")).unwrap();
    assert!(table.contains("| wr2 | 1 | all | 2 |"), "{table}");
    assert!(table.contains("| wr2 | 1 | 1 | 2 |"), "{table}");
    assert!(vout.join("comparison.svg").is_file());
}

#[test]
fn a_corrupt_cell_is_named_and_the_others_go_on() {
    let dir = scratch("corrupt");
    let root = dir.join("root");
    let root_s = root.to_str().unwrap();
    let file = dir.join("two.toml");
    std::fs::write(
        &file,
        "overrides = { \"gps.iterations\" = 1, \"init_optimizer.iterations\" = 100 }\n[[cells]]\nconfigs = [\"smoke\"]\ntrain_terrains = [1]\nseeds = [0, 1]\n",
    )
    .unwrap();
    let file = file.to_str().unwrap();
    ok(&output(grid(&["run", file, "--root", root_s])));
    let good = root.join("smoke-t1-s1/result.json");
    let good_bytes = std::fs::read(&good).unwrap();
    for (broken, garbage) in [
        ("result.json", "{\"train_success\": 0.5,"),
        ("config.toml", "steps = \"many\""),
    ] {
        let path = root.join("smoke-t1-s0").join(broken);
        let original = std::fs::read(&path).unwrap();
        std::fs::write(&path, garbage).unwrap();
        // Listed as corrupt with the reason, the other cell as done.
        let list = output(grid(&["list", file, "--root", root_s]));
        ok(&list);
        let text = String::from_utf8_lossy(&list.stdout);
        assert!(
            text.contains("smoke-t1-s0") && text.contains("corrupt:"),
            "{text}"
        );
        assert!(text.contains(broken), "{text}");
        assert!(text.contains("done: train"), "{text}");
        // Reported without it, naming it.
        let out = dir.join(format!("report-{broken}"));
        let report = output(grid(&[
            "report",
            file,
            "--root",
            root_s,
            "--out",
            out.to_str().unwrap(),
        ]));
        ok(&report);
        assert!(String::from_utf8_lossy(&report.stderr).contains("smoke-t1-s0 is corrupt"));
        let results = json_file(&out.join("results.json"));
        assert_eq!(results["cells_finished"], 1, "{results}");
        // Not trained over: the run names it and fails, the other cell untouched.
        fails_with(
            &output(grid(&["run", file, "--root", root_s])),
            "smoke-t1-s0",
        );
        fails_with(
            &output(grid(&["run", file, "--root", root_s, "--task-index", "0"])),
            "corrupt",
        );
        assert_eq!(std::fs::read(&path).unwrap(), garbage.as_bytes());
        assert_eq!(std::fs::read(&good).unwrap(), good_bytes);
        std::fs::write(&path, original).unwrap();
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_listing_cut_short_by_its_reader_ends_quietly() {
    // `grid list | head -1`: the reader closes the pipe after one line; the lister
    // must end by SIGPIPE, as command-line tools do, not panic on the closed pipe.
    let dir = scratch("pipe");
    let mut lister = grid(&["list", SMOKE, "--root", dir.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(lister.stdout.take());
    let out = lister.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    // Ended by SIGPIPE (13), or done before the reader closed the pipe.
    use std::os::unix::process::ExitStatusExt;
    assert!(
        out.status.signal() == Some(13) || out.status.success(),
        "{:?}",
        out.status
    );
}

/// Waits until no process holds the `flock` on `path`: a blocking `flock`, which the
/// kernel grants the moment the killed holder's descriptor closes (a guard of ten
/// minutes only turns a hang into a failure).
fn wait_for_lock(path: &Path) {
    use std::os::fd::AsRawFd;
    // A lock whose holder ended normally is gone with it.
    let Ok(file) = std::fs::File::open(path) else {
        return;
    };
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        // SAFETY: flock on a descriptor this thread owns; closing the file releases it.
        let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX) };
        tx.send(rc).ok();
    });
    let rc = rx
        .recv_timeout(Duration::from_secs(600))
        .unwrap_or_else(|_| {
            panic!(
                "{} still locked ten minutes after its runner was killed",
                path.display()
            )
        });
    assert_eq!(rc, 0, "flock {}", path.display());
}

/// results.json without what depends on timing or the machine (wall time, memory,
/// threads: a run's numbers do not depend on its threads).
fn comparable(path: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = json_file(path);
    for c in v["cells"].as_array_mut().unwrap() {
        let c = c.as_object_mut().unwrap();
        c.remove("seconds");
        c.remove("peak_memory_bytes");
        c.remove("threads");
        c.remove("cpu_seconds");
    }
    for g in v["groups"].as_array_mut().unwrap() {
        let g = g.as_object_mut().unwrap();
        g.remove("median_seconds");
        g.remove("median_cpu_seconds");
        g.remove("peak_memory_bytes");
    }
    v.as_object_mut().unwrap().remove("core_hours");
    v.as_object_mut().unwrap().remove("cpu_hours");
    v
}

#[test]
fn a_killed_grid_resumes_to_the_uninterrupted_result_and_reports() {
    let dir = scratch("kill");
    let (a, b) = (dir.join("a"), dir.join("b"));
    let (a_s, b_s) = (a.to_str().unwrap(), b.to_str().unwrap());

    // Uninterrupted, two cells at a time.
    ok(&output(grid(&["run", SMOKE, "--root", a_s, "--jobs", "2"])));
    let list = output(grid(&["list", SMOKE, "--root", a_s]));
    ok(&list);
    let text = String::from_utf8_lossy(&list.stdout);
    assert_eq!(text.matches("done:").count(), 4);
    assert!(text.ends_with("all 4 cells done\n"), "{text}");
    let report_a = dir.join("report-a");
    report(a_s, &report_a);
    // θ⁰'s success in the report is its checkpoint's: re-evaluated on the validation
    // terrains, cell by cell.
    let reported: serde_json::Value = json_file(&report_a.join("results.json"));
    for cell in reported["cells"].as_array().unwrap() {
        let id = cell["id"].as_str().unwrap();
        let init = a.join(id).join("models").join(id).join("init.bpk");
        let json = eval(&init, "val");
        assert_eq!(
            json["success_rate"], cell["initial_success"]["val"],
            "cell {id}: {json}"
        );
    }

    // Cell 0 alone, as a Slurm task would; then the whole grid, whose next cell stops
    // at a kill point after its initialization was committed; the runner is SIGKILLed
    // there (its cell dies with it), and run again.
    ok(&output(grid(&[
        "run",
        SMOKE,
        "--root",
        b_s,
        "--task-index",
        "0",
    ])));
    // The kill point: a few after the cell's first commit, as a run of the same cell
    // numbers them (its DDP, guiding samples and θ⁰'s fit from the cache grid `a` filled).
    let c = dir.join("c");
    let listing = output(
        grid(&[
            "run",
            SMOKE,
            "--root",
            c.to_str().unwrap(),
            "--task-index",
            "1",
        ])
        .env("GPS_BIPED_KILL_POINTS", "list"),
    );
    ok(&listing);
    let committed: usize = String::from_utf8_lossy(&listing.stderr)
        .lines()
        .filter_map(|l| l.strip_prefix("kill-point "))
        .find(|l| l.contains("write state.json: renamed"))
        .and_then(|l| l.split_once(' '))
        .map(|(n, _)| n.parse().unwrap())
        .expect("the cell commits its initialization");
    let kill_at = (committed + 5).to_string();
    let mut runner = grid(&["run", SMOKE, "--root", b_s, "--jobs", "1"])
        .env("GPS_BIPED_KILL_AT", &kill_at)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let log = b.join("smoke-t1-s1/train.log");
    let start = Instant::now();
    loop {
        let stopped = std::fs::File::open(&log)
            .map(|f| {
                std::io::BufReader::new(f)
                    .lines()
                    .map_while(Result::ok)
                    .any(|l| l.ends_with("waiting for SIGKILL"))
            })
            .unwrap_or(false);
        if stopped {
            break;
        }
        assert!(
            runner.try_wait().unwrap().is_none(),
            "the runner ended before the kill point"
        );
        assert!(
            start.elapsed() < Duration::from_secs(600),
            "no kill point came"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    runner.kill().unwrap();
    runner.wait().unwrap();
    assert!(!b.join("smoke-t1-s1/result.json").exists());
    assert!(
        b.join("smoke-t1-s1/models/smoke-t1-s1/state.json").exists(),
        "killed before a commit"
    );
    // The cell's process dies with the runner, soon: the grid is run again once its lock
    // is free (run while it is held, the killed cell would fail and the others train).
    wait_for_lock(&b.join("smoke-t1-s1/lock"));
    let rerun = output(grid(&["run", SMOKE, "--root", b_s, "--jobs", "1"]));
    ok(&rerun);
    let stdout = String::from_utf8_lossy(&rerun.stdout);
    assert!(stdout.contains("1 finished, 3 to train"), "{stdout}");
    let report_b = dir.join("report-b");
    report(b_s, &report_b);
    assert_eq!(
        comparable(&report_a.join("results.json")),
        comparable(&report_b.join("results.json"))
    );

    // The report: all cells, the table, the charts, each cell's checkpoint.
    // The uninterrupted cells ran one thread each (two at a time), the resumed grid's two
    // threads: the estimates agree to the last bit anyway (compared above).
    let results: serde_json::Value = json_file(&report_a.join("results.json"));
    assert_eq!(results["cells_finished"], 4);
    assert_eq!(results["groups"][0]["seeds"].as_array().unwrap().len(), 4);
    // Every cell of the resumed grid, the killed one too, recorded the CPU time of its
    // sittings: some, and no more than its threads (and the main one) could use.
    let resumed: serde_json::Value = json_file(&report_b.join("results.json"));
    assert_eq!(resumed["cells_with_cpu_hours"], 4);
    for c in resumed["cells"].as_array().unwrap() {
        let cpu = c["cpu_seconds"].as_f64().unwrap();
        let threads = c["threads"].as_f64().unwrap();
        assert!(
            cpu > 0.0 && cpu <= (threads + 1.0) * c["seconds"].as_f64().unwrap() + 1.0,
            "{c}"
        );
    }
    let table = std::fs::read_to_string(report_a.join("table.md")).unwrap();
    assert!(
        table.contains("| deep20 | softplus | paper | 1 | 4 |"),
        "{table}"
    );
    assert!(
        std::fs::read(report_a.join("chart.png"))
            .unwrap()
            .starts_with(b"\x89PNG")
    );
    assert!(
        std::fs::read_to_string(report_a.join("chart.svg"))
            .unwrap()
            .contains("<svg")
    );
    // Re-evaluating a reported checkpoint gives its recorded test success exactly.
    let cell = &results["cells"][2];
    let model = report_a
        .join("cells")
        .join(cell["id"].as_str().unwrap())
        .join("best.bpk");
    let eval = output(
        Command::new(env!("CARGO_BIN_EXE_eval"))
            .current_dir(repo())
            .args([
                "--model",
                model.to_str().unwrap(),
                "--terrain",
                "test-00",
                "--terrain",
                "test-01",
            ])
            .args(["--trials", "2", "--steps", "200"]),
    );
    ok(&eval);
    let stdout = String::from_utf8_lossy(&eval.stdout);
    let json: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(json["success_rate"], cell["test_success"], "{json}");
}

#[test]
fn slurm_scripts_hold_one_task_per_cell_and_a_dependent_report() {
    let dir = scratch("slurm");
    let root = dir.join("root");
    let out = output(grid(&[
        "slurm",
        SMOKE,
        "--root",
        root.to_str().unwrap(),
        "--max-parallel",
        "3",
    ]));
    ok(&out);
    let cells = std::fs::read_to_string(root.join("slurm/cells.sbatch")).unwrap();
    assert!(cells.contains("#SBATCH --array=0-3%3"), "{cells}");
    assert!(
        cells.contains("--task-index \"$SLURM_ARRAY_TASK_ID\""),
        "{cells}"
    );
    let submit = std::fs::read_to_string(root.join("slurm/submit.sh")).unwrap();
    assert!(submit.contains("--dependency=afterany:"), "{submit}");
    assert!(
        std::fs::read_to_string(root.join("slurm/report.sbatch"))
            .unwrap()
            .contains(" report ")
    );
}

#[test]
fn three_committed_cells_of_the_paper_grid_walk_exactly_their_recorded_test_trials() {
    three_recorded_cells_reproduce(&repo().join("experiments/results/paper-grid"));
}

#[test]
fn three_committed_cells_of_the_future_works_tuning_walk_exactly_their_recorded_test_trials() {
    three_recorded_cells_reproduce(&repo().join("experiments/results/future-work/tuning"));
}

/// The future work's grid on today's build, and its baseline (the paper grid's cells
/// trained again on the same build).
#[test]
fn three_committed_cells_of_the_future_works_grid_walk_exactly_their_recorded_test_trials() {
    three_recorded_cells_reproduce(&repo().join("experiments/results/future-work/grid"));
}

#[test]
fn three_committed_cells_of_the_paper_rerun_walk_exactly_their_recorded_test_trials() {
    three_recorded_cells_reproduce(&repo().join("experiments/results/paper-rerun"));
}

/// The importance-weight remedy's cells (the own-success acceptance rule).
#[test]
fn three_committed_cells_of_the_own_success_grid_walk_exactly_their_recorded_test_trials() {
    three_recorded_cells_reproduce(&repo().join("experiments/results/own-success"));
}

/// Deep 50 trained on DDP distributions linearized by one-sided differences.
#[test]
fn the_committed_cells_of_the_ddp_forward_grid_walk_exactly_their_recorded_test_trials() {
    three_recorded_cells_reproduce(&repo().join("experiments/results/ddp-forward"));
}

/// The future work's first cells, archived when the grid started again on today's build
/// (their checkpoints still evaluate as recorded: evaluation does not run Φ's kernels).
#[test]
fn three_archived_cells_of_the_future_works_grid_walk_exactly_their_recorded_test_trials() {
    three_recorded_cells_reproduce(
        &repo().join("experiments/results/archive/future-work-grid-f64"),
    );
}

/// A committed grid's checkpoints, re-evaluated by the paper's protocol on the test
/// terrains: the cells with the lowest, the median and the highest recorded test
/// success (ties by id), so a checkpoint that does not match its row cannot hide.
fn three_recorded_cells_reproduce(dir: &Path) {
    let results: serde_json::Value = json_file(&dir.join("results.json"));
    let mut cells: Vec<&serde_json::Value> = results["cells"].as_array().unwrap().iter().collect();
    assert!(
        cells.len() >= 3,
        "the committed grid has fewer than 3 cells"
    );
    cells.sort_by(|a, b| {
        let key = |c: &serde_json::Value| c["test_success"].as_f64().unwrap();
        key(a)
            .total_cmp(&key(b))
            .then_with(|| a["id"].as_str().cmp(&b["id"].as_str()))
    });
    for cell in [cells[0], cells[cells.len() / 2], cells[cells.len() - 1]] {
        let id = cell["id"].as_str().unwrap();
        let json = eval(&dir.join("cells").join(id).join("best.bpk"), "test");
        assert_eq!(
            json["success_rate"], cell["test_success"],
            "cell {id}: {json}"
        );
    }
}
