//! Resume after a kill, at listed instants and at every one: the resumed run ends as
//! the uninterrupted reference does, with the same state, samples and logs. Also the
//! other ways a run can be interrupted: a damaged cache, a second process on the same
//! run, a closed standard output and a full disk.

use super::*;

/// `train` with extra environment variables, its standard error read line by line.
pub(crate) fn spawn_train(args: &[&str], env: &[(&str, &str)]) -> std::process::Child {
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
pub(crate) fn kill_points(args: &[&str]) -> (Vec<String>, serde_json::Value) {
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
pub(crate) fn kill_at(args: &[&str], n: usize) -> String {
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

/// The outcome of `train ARGS --resume`, which must succeed.
pub(crate) fn resumed_outcome(args: &[String], models: &Path) -> serde_json::Value {
    let mut resume = args.to_vec();
    resume.push("--resume".into());
    let out = train(&strs(&resume));
    ok(&out);
    outcome(&last_json(&out), models)
}

/// The parts of a run that must not depend on how often it was interrupted: the final
/// JSON without timings and paths, and the state's history, sampled policies and
/// logged numbers without timings.
pub(crate) fn outcome(json: &serde_json::Value, models: &Path) -> serde_json::Value {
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
        "mdgps": state["mdgps"],
    })
}

/// `train`'s arguments for a config and a DDP cache directory.
pub(crate) fn config_and_cache(config: &Path, cache: &Path) -> Vec<String> {
    vec![
        "--config".into(),
        config.to_str().unwrap().into(),
        "--cache-dir".into(),
        cache.to_str().unwrap().into(),
    ]
}

/// The uninterrupted smoke run the kill tests compare against, made once per test
/// binary (the first test to ask makes it; the others wait): its kill points with DDP
/// computed and with DDP, the guiding samples and θ⁰'s fit from the cache, its outcome,
/// and the cache it filled, which every warm run of this binary reuses.
pub(crate) struct Reference {
    pub(crate) cache: PathBuf,
    cold_points: Vec<String>,
    warm_points: Vec<String>,
    expected: serde_json::Value,
}

pub(crate) fn reference() -> &'static Reference {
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
        // The second run read θ⁰ from the cache: it never stepped the supervised fit.
        let fits = |points: &[String]| points.iter().filter(|p| p.contains("supervised")).count();
        assert!(fits(&cold_points) > 0, "the first run fitted θ⁰");
        assert_eq!(
            fits(&warm_points),
            0,
            "the second run read θ⁰'s fit from the cache"
        );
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
pub(crate) fn nth_point(points: &[String], label: &str, which: f64) -> usize {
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
        assert_eq!(
            resumed_outcome(&args, &dir.join("models/smoke")),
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
            ("write init.bpk: before the rename", 0.0),
            ("write policy.json: renamed", 0.0),
            ("evaluate on the validation terrains", 0.0),
            ("write state.json: before the rename", 0.0),
            ("write state.json: renamed", 0.0),
            ("sampling", 0.1),
        ],
    );
}

/// The distributions and guiding samples of the cache `from` (but for files other runs
/// are writing right now), copied into `to`, without θ⁰'s fits: a run with it fits θ⁰,
/// as a run that lists its kill points before any fit is cached does.
pub(crate) fn copy_without_fits(from: &Path, to: &Path) {
    for sub in ["", "guiding-samples"] {
        std::fs::create_dir_all(to.join(sub)).unwrap();
        for entry in std::fs::read_dir(from.join(sub)).unwrap().flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let keep = name.ends_with(".json") || name.ends_with(".bin");
            if entry.path().is_file() && keep && !name.starts_with('.') {
                std::fs::copy(entry.path(), to.join(sub).join(&name)).unwrap();
            }
        }
    }
}

/// A warm run reads θ⁰'s fit from the cache, so a kill inside the fit needs a cold one.
#[test]
fn a_run_killed_in_its_supervised_fit_resumes_to_the_uninterrupted_result() {
    kill_and_resume("kill-fit", true, &[("supervised", 0.5)]);
}

/// The reference's second run read its guiding samples back from the cache its first
/// run wrote, and ended as the first did. A damaged entry is never trusted: a run with
/// it draws the samples again, ends the same, and leaves a whole entry behind.
#[test]
fn damaged_cached_guiding_samples_are_drawn_again_to_the_same_result() {
    let reference = reference();
    let base = scratch("damaged-samples");
    let cache = base.join("cache");
    copy_without_fits(&reference.cache, &cache);
    let entries: Vec<PathBuf> = std::fs::read_dir(cache.join("guiding-samples"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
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

/// Spawns `command` to pause at its `n`-th kill point until `go` exists, and returns once
/// it has paused: the child, and its standard error as a whole once it ends.
fn paused_at(
    command: &mut Command,
    n: usize,
    go: &Path,
) -> (std::process::Child, std::thread::JoinHandle<String>) {
    let mut child = command
        .env("GPS_BIPED_KILL_AT", n.to_string())
        .env("GPS_BIPED_PAUSE_UNTIL", go)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let log = std::thread::spawn(move || {
        use std::io::BufRead;
        let mut log = String::new();
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if line.contains("paused until") {
                tx.send(()).ok();
            }
            log.push_str(&line);
            log.push('\n');
        }
        log
    });
    rx.recv_timeout(Duration::from_secs(600))
        .expect("the run never paused");
    (child, log)
}

/// A rebuild that replaces the binary of a running training (cargo writing
/// `target/release/train` anew, or `cp` then `mv`) leaves the run keyed by the build it
/// runs: it reads θ⁰'s fit from the entry its own build wrote, and ends as before.
#[test]
fn a_training_whose_binary_is_replaced_still_reads_its_own_builds_fits() {
    let reference = reference();
    let base = scratch("replaced-binary");
    let cache = base.join("cache");
    copy_without_fits(&reference.cache, &cache);
    let exe = base.join("train");
    std::fs::copy(env!("CARGO_BIN_EXE_train"), &exe).unwrap();
    let run = |name: &str| -> (Command, PathBuf) {
        let dir = base.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        let mut command = Command::new(&exe);
        command.args(config_and_cache(&smoke_config(&dir, ""), &cache));
        (command, dir.join("models/smoke"))
    };
    // The copy's first run fits θ⁰ and caches it under the copy's build.
    let (mut first, _) = run("first");
    ok(&first.output().unwrap());
    // The second pauses at its first kill point, before its initialization; the binary
    // is replaced there, and it goes on.
    let (mut second, models) = run("second");
    let go = base.join("go");
    let (child, log) = paused_at(&mut second, 1, &go);
    let new = base.join("train.new");
    std::fs::write(&new, b"another build").unwrap();
    std::fs::rename(&new, &exe).unwrap();
    std::fs::write(&go, "").unwrap();
    let out = child.wait_with_output().unwrap();
    let log = log.join().unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{log}");
    assert!(
        said.contains("read from the cache"),
        "θ⁰ was fitted again: {said}{log}"
    );
    assert_eq!(outcome(&last_json(&out), &models), reference.expected);
    std::fs::remove_dir_all(&base).ok();
}

#[test]
fn a_second_process_on_a_running_run_is_refused_at_once_and_the_first_finishes_alone() {
    let reference = reference();
    let base = scratch("two-processes");
    let args = config_and_cache(&smoke_config(&base, ""), &reference.cache);
    // The first process pauses at a kill point inside its GPS iterations …
    let go = base.join("go");
    let n = nth_point(&reference.warm_points, "optimize Φ", 0.5);
    let mut command = Command::new(env!("CARGO_BIN_EXE_train"));
    command.args(&args);
    let (first, _) = paused_at(&mut command, n, &go);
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
        // CI runs as root and sets the variable, so there the test cannot be skipped.
        assert!(
            std::env::var_os("GPS_BIPED_REQUIRE_FULL_DISK_TEST").is_none(),
            "GPS_BIPED_REQUIRE_FULL_DISK_TEST is set, but a size-limited tmpfs could not be mounted (root and mount(8) are needed)"
        );
        eprintln!(
            "SKIPPED a_full_disk_ends_the_run_with_a_clear_error_and_a_resume_finishes_it: mounting a size-limited tmpfs needs root"
        );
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
    assert!(
        stderr.contains("No space left on device"),
        "the error gives no OS reason: {stderr}"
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
