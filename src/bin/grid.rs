//! Many trainings: `grid run experiments/grids/paper.toml` trains every cell of a grid
//! (N at a time, skipping finished cells, resuming interrupted ones), `grid report`
//! aggregates them into a table and a Figure-2 chart, `grid slurm` writes a job array
//! for a Slurm cluster, `grid list` shows the cells and where each stands.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail, ensure};
use clap::{Parser, Subcommand};
use gps_biped::grid::{Grid, Status, report};

#[derive(Parser, Debug)]
#[command(about = "Run, report and schedule grids of GPS trainings")]
struct Args {
    #[command(flatten)]
    data: gps_biped::cli::DataDir,
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Args, Debug)]
struct GridArgs {
    /// The grid file (e.g. experiments/grids/paper.toml).
    file: PathBuf,
    /// Where the cells live (default runs/grid/<grid name>).
    #[arg(long)]
    root: Option<PathBuf>,
    /// The committed record of finished cells, which the report writes and which counts
    /// its cells as finished (default: the grid file's `record`).
    #[arg(long)]
    record: Option<PathBuf>,
}

impl GridArgs {
    fn load(&self) -> Result<Grid> {
        Grid::load(&self.file, self.root.clone(), self.record.clone())
    }
}

/// Where the report goes unless told: the grid's record, or experiments/results/<name>.
fn report_dir(g: &Grid) -> PathBuf {
    g.record
        .clone()
        .unwrap_or_else(|| PathBuf::from("experiments/results").join(&g.name))
}

#[derive(Subcommand, Debug)]
enum What {
    /// Train the cells: all of them, `--jobs` at a time, or one (`--task-index`).
    Run {
        #[command(flatten)]
        grid: GridArgs,
        /// Cells trained at once (default: what the cores and memory hold, 2 cores and
        /// 4 GB each).
        #[arg(long)]
        jobs: Option<usize>,
        /// Train only the cell with this index (0-based, the order of `grid list`), in
        /// this process: what each task of a Slurm job array runs.
        #[arg(long)]
        task_index: Option<usize>,
        /// With `--task-index`: the cell that index must name (what `grid run` passes
        /// its cell processes, so that a grid file edited while it runs is refused, not
        /// trained under another cell's name).
        #[arg(long, requires = "task_index")]
        cell_id: Option<String>,
    },
    /// List the cells in order with their status.
    List {
        #[command(flatten)]
        grid: GridArgs,
    },
    /// Aggregate the finished cells: results.json, table.md, chart.png/.svg and each
    /// cell's best checkpoint.
    Report {
        #[command(flatten)]
        grid: GridArgs,
        /// Output directory (default the grid's record, else experiments/results/<grid
        /// name>).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Write a Slurm job array (one cell per task) and the report as a dependent job.
    Slurm {
        #[command(flatten)]
        grid: GridArgs,
        /// Most tasks running at once (`--array=0-(n-1)%K`).
        #[arg(long, default_value_t = 16)]
        max_parallel: usize,
        #[arg(long, default_value_t = 2)]
        cpus_per_task: usize,
        #[arg(long, default_value_t = 4)]
        mem_gb: usize,
        /// Time limit per task (Slurm's format).
        #[arg(long, default_value = "04:00:00")]
        time: String,
        /// Where the scripts go (default <root>/slurm).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Where the report goes (default as `report`'s).
        #[arg(long)]
        report_out: Option<PathBuf>,
    },
}

/// This binary's path, read at start: once a rebuild replaces the file, the running
/// process's own link names a deleted file, and new cells start from the path.
static EXE: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();

fn exe() -> Result<&'static PathBuf> {
    if let Some(p) = EXE.get() {
        return Ok(p);
    }
    let p = std::env::current_exe().context("cannot find this program's path")?;
    Ok(EXE.get_or_init(|| p))
}

fn main() -> ExitCode {
    // SIGPIPE stays ignored: a closed standard output must not end a training.
    gps_biped::memory::retain_freed_memory();
    if let Err(e) = exe() {
        return gps_biped::cli::finish(Err(e));
    }
    gps_biped::cli::finish(run(Args::parse()))
}

fn run(args: Args) -> Result<()> {
    args.data.apply()?;
    match args.what {
        What::Run {
            grid,
            jobs,
            task_index,
            cell_id,
        } => {
            let g = grid.load()?;
            match task_index {
                Some(i) => {
                    if let (Some(expected), Some(cell)) = (&cell_id, g.cells.get(i)) {
                        ensure!(
                            &cell.id == expected,
                            "{} changed since `grid run` started: cell {i} is now {}, not {expected}; run `grid run` again",
                            grid.file.display(),
                            cell.id
                        );
                    }
                    let r = g.run_cell(i)?;
                    gps_biped::say!("{}", serde_json::to_string(&r)?);
                    Ok(())
                }
                None => run_all(&g, &grid, jobs),
            }
        }
        What::List { grid } => {
            let g = grid.load()?;
            let mut finished_seconds = Vec::new();
            for (i, cell) in g.cells.iter().enumerate() {
                let status = match g.status(cell)? {
                    Status::New => "new".to_string(),
                    Status::Started => "started".to_string(),
                    Status::Done(r) => {
                        finished_seconds.push(r.seconds);
                        format!(
                            "done: train {:.2}, val {:.2}, test {:.2}, {:.0} s{}",
                            r.train_success,
                            r.val_success,
                            r.test_success,
                            r.seconds,
                            if g.result_dir(cell) == g.cell_dir(cell) {
                                ""
                            } else {
                                " (recorded)"
                            }
                        )
                    }
                    Status::Stale(keys) => {
                        format!("stale: ran with another {}", keys.join(", "))
                    }
                    Status::Corrupt(why) => format!("corrupt: {why}"),
                };
                gps_biped::say!("{i:>3}  {:<28} {status}", cell.id);
            }
            gps_biped::say!("{}", remaining(g.cells.len(), &finished_seconds));
            Ok(())
        }
        What::Report { grid, out } => {
            let g = grid.load()?;
            let out = out.unwrap_or_else(|| report_dir(&g));
            let (done, total) = report::write(&g, &out)?;
            gps_biped::say!("{done} of {total} cells reported in {}", out.display());
            gps_biped::say!(
                "{}",
                serde_json::json!({"grid": g.name, "cells_finished": done, "cells_total": total, "out": out})
            );
            Ok(())
        }
        What::Slurm {
            grid,
            max_parallel,
            cpus_per_task,
            mem_gb,
            time,
            out,
            report_out,
        } => slurm(
            &grid,
            max_parallel,
            cpus_per_task,
            mem_gb,
            &time,
            out,
            report_out,
        ),
    }
}

/// The command line that trains cell `index` (`id`) in a process of its own.
fn cell_command(grid: &GridArgs, root: &Path, index: usize, id: &str) -> Result<Command> {
    let mut cmd = Command::new(exe()?);
    if let Ok(data) = gps_biped::data::dir() {
        cmd.arg("--data-dir").arg(data);
    }
    cmd.arg("run").arg(&grid.file).arg("--root").arg(root);
    if let Some(record) = &grid.record {
        cmd.arg("--record").arg(record);
    }
    cmd.arg("--task-index").arg(index.to_string());
    cmd.arg("--cell-id").arg(id);
    Ok(cmd)
}

fn default_jobs() -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let memory_gb = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| {
            m.lines()
                .find(|l| l.starts_with("MemAvailable:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(4.0, |kb| kb / 1e6);
    (cores / 2).min((memory_gb / 4.0) as usize).max(1)
}

/// Trains every unfinished cell, `jobs` processes at a time, each with its share of the
/// cores; prints the progress whenever a cell ends. A failed cell does not stop the
/// others; the command fails at the end if any did.
fn run_all(g: &Grid, args: &GridArgs, jobs: Option<usize>) -> Result<()> {
    let jobs = jobs.unwrap_or_else(default_jobs);
    ensure!(jobs >= 1, "--jobs must be at least 1");
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = (cores / jobs).max(1);
    g.refuse_stale()?;
    let mut todo: Vec<usize> = Vec::new();
    let mut done = 0usize;
    let mut corrupt = Vec::new();
    for (i, cell) in g.cells.iter().enumerate() {
        match g.status(cell)? {
            Status::Done(_) => done += 1,
            Status::Corrupt(why) => {
                eprintln!("cell {} is corrupt, so it is skipped: {why}", cell.id);
                corrupt.push(cell.id.clone());
            }
            _ => todo.push(i),
        }
    }
    gps_biped::say!(
        "grid {}: {} cells, {done} finished, {} to train, {jobs} at a time ({threads} threads each); logs in {}/<cell>/train.log",
        g.name,
        g.cells.len(),
        todo.len(),
        g.root.display()
    );
    todo.reverse();
    let start = Instant::now();
    let mut running: Vec<(usize, Child, Instant)> = Vec::new();
    let mut durations: Vec<f64> = Vec::new();
    let mut failed: Vec<String> = Vec::new();
    loop {
        while running.len() < jobs {
            let Some(i) = todo.pop() else { break };
            let cell = &g.cells[i];
            let dir = g.cell_dir(cell);
            std::fs::create_dir_all(&dir)?;
            let log = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(dir.join("train.log"))?;
            let mut cmd = cell_command(args, &g.root, i, &cell.id)?;
            cmd.env("RAYON_NUM_THREADS", threads.to_string())
                .stdin(Stdio::null())
                .stdout(log.try_clone()?)
                .stderr(log);
            die_with_parent(&mut cmd);
            match cmd.spawn() {
                Ok(child) => running.push((i, child, Instant::now())),
                Err(e) => {
                    gps_biped::say!("FAILED {}: cannot start its process ({e})", cell.id);
                    failed.push(cell.id.clone());
                }
            }
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
        let mut k = 0;
        while k < running.len() {
            if let Some(status) = running[k].1.try_wait()? {
                let (i, _, began) = running.remove(k);
                let id = &g.cells[i].id;
                if status.success() {
                    done += 1;
                    durations.push(began.elapsed().as_secs_f64());
                } else {
                    failed.push(id.clone());
                }
                let left = todo.len() + running.len();
                let eta = if durations.is_empty() {
                    "unknown".to_string()
                } else {
                    let mut d = durations.clone();
                    d.sort_by(f64::total_cmp);
                    let per = d[d.len() / 2];
                    format!("{:.0} min", per * left as f64 / jobs as f64 / 60.0)
                };
                gps_biped::say!(
                    "{} {id}: {done} done, {} running, {} left, {} failed; {:.0} min so far, about {eta} to go",
                    if status.success() {
                        "finished"
                    } else {
                        "FAILED"
                    },
                    running.len(),
                    todo.len(),
                    failed.len(),
                    start.elapsed().as_secs_f64() / 60.0
                );
            } else {
                k += 1;
            }
        }
    }
    if !failed.is_empty() {
        bail!(
            "{} cells failed (see their train.log): {}",
            failed.len(),
            failed.join(", ")
        );
    }
    ensure!(
        corrupt.is_empty(),
        "{} cells are corrupt and were not trained: {} (move their directories away to train them again)",
        corrupt.len(),
        corrupt.join(", ")
    );
    gps_biped::say!(
        "{}",
        serde_json::json!({"grid": g.name, "cells_finished": done, "cells_total": g.cells.len()})
    );
    Ok(())
}

/// A cell's process is killed with the runner, so no orphan keeps training a cell that
/// a later runner would resume.
fn die_with_parent(cmd: &mut Command) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: prctl is async-signal-safe and touches only the child.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn slurm(
    args: &GridArgs,
    max_parallel: usize,
    cpus: usize,
    mem_gb: usize,
    time: &str,
    out: Option<PathBuf>,
    report_out: Option<PathBuf>,
) -> Result<()> {
    ensure!(
        max_parallel >= 1 && cpus >= 1 && mem_gb >= 1,
        "--max-parallel, --cpus-per-task and --mem-gb must be positive"
    );
    let g = args.load()?;
    // A job array over stale cells would skip or resume them under another recipe.
    g.refuse_stale()?;
    let abs = |p: &Path| -> Result<PathBuf> {
        std::path::absolute(p).with_context(|| format!("cannot resolve {}", p.display()))
    };
    let root = abs(&g.root)?;
    let out = out.unwrap_or_else(|| root.join("slurm"));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let out = abs(&out)?;
    let report_out = abs(&report_out.unwrap_or_else(|| report_dir(&g)))?;
    let record = match &g.record {
        Some(r) => format!(" --record '{}'", abs(r)?.display()),
        None => String::new(),
    };
    let exe = exe()?;
    let cwd = std::env::current_dir()?;
    let file = abs(&args.file)?;
    let data = match gps_biped::data::dir() {
        Ok(d) => format!(" --data-dir '{}'", abs(&d)?.display()),
        Err(_) => String::new(),
    };
    let n = g.cells.len();
    let header = |name: &str, extra: &str| {
        format!(
            "#!/bin/bash\n#SBATCH --job-name=gps-{}-{name}\n#SBATCH --cpus-per-task={cpus}\n#SBATCH --mem={mem_gb}G\n#SBATCH --time={time}\n{extra}cd '{}'\nexport RAYON_NUM_THREADS=$SLURM_CPUS_PER_TASK\n",
            g.name,
            cwd.display()
        )
    };
    let array = header(
        "cells",
        &format!(
            "#SBATCH --array=0-{}%{max_parallel}\n#SBATCH --output={}/cell-%a.out\n",
            n - 1,
            out.display()
        ),
    ) + &format!(
        "exec '{}'{data} run '{}' --root '{}'{record} --task-index \"$SLURM_ARRAY_TASK_ID\"\n",
        exe.display(),
        file.display(),
        root.display()
    );
    let report = header(
        "report",
        &format!("#SBATCH --output={}/report.out\n", out.display()),
    ) + &format!(
        "exec '{}'{data} report '{}' --root '{}'{record} --out '{}'\n",
        exe.display(),
        file.display(),
        root.display(),
        report_out.display()
    );
    let submit = format!(
        "#!/bin/bash\n# Submits the grid's {n} cells as a job array and the report after them.\nset -eu\ncd '{}'\njob=$(sbatch --parsable cells.sbatch)\nreport=$(sbatch --parsable --dependency=afterany:\"$job\" report.sbatch)\necho \"cells: job $job, report: job $report\"\n",
        out.display()
    );
    for (name, text) in [
        ("cells.sbatch", &array),
        ("report.sbatch", &report),
        ("submit.sh", &submit),
    ] {
        let path = out.join(name);
        gps_biped::io::write_atomic(&path, text.as_bytes())?;
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755))?;
    }
    gps_biped::say!(
        "{n} cells as a job array of at most {max_parallel} tasks at once: run {}/submit.sh",
        out.display()
    );
    gps_biped::say!(
        "{}",
        serde_json::json!({"grid": g.name, "cells": n, "scripts": out, "submit": out.join("submit.sh")})
    );
    Ok(())
}

/// How much of a grid is done, and what the rest would take one worker at the finished
/// cells' mean training time (the cells differ, so it is a rough figure).
fn remaining(total: usize, finished_seconds: &[f64]) -> String {
    let done = finished_seconds.len();
    let left = total - done;
    if done == 0 {
        return format!("0 of {total} cells done");
    }
    if left == 0 {
        return format!("all {total} cells done");
    }
    let mean = finished_seconds.iter().sum::<f64>() / done as f64;
    format!(
        "{done} of {total} cells done; {left} to go, about {:.1} hours of one worker ({left} × {mean:.0} s, the finished cells' mean)",
        left as f64 * mean / 3600.0
    )
}
