"""GPS against the RL baselines, with environment steps counted honestly (issue 29).

    python -m gps_biped.compare --add runs/rl/ppo-1.26M-s0     # record a finished run
    python -m gps_biped.compare                                # results.json, table.md, chart

A baseline run (``python -m gps_biped.baselines train``) is recorded by copying its
``result.json`` and ``curve.jsonl`` (not its model) into
``experiments/results/rl-baselines/runs/<run>/``. The comparison then reads every recorded
run, the paper grid's 10-terrain GPS cells (mean and 95% interval over their 3 seeds,
``experiments/results/paper-grid/results.json``) and, when measured, DDP's simulator steps
on the training terrains (``ddp-steps.json``, from ``experiments/rl-baselines/ddp-steps.sh``).

GPS's steps are counted two ways:

- **rolled out**: the guiding samples (80 per terrain) and the on-policy samples (10 per
  terrain before the first iteration, in every iteration, and after every rejected one),
  700 steps each; evaluation trials excluded, as the baselines' validation trials are;
- **with DDP**: those plus every simulator step DDP took (the SIMBICON demonstration,
  the finite differences, the line searches and their noisy scoring trials).

The paper grid's records do not keep each cell's rejections, so its on-policy count is a
range: from no rejection (1100 trajectories) to all ten (2100).
Needs matplotlib for the chart.
"""

import argparse
import json
import math
import pathlib
import shutil
import statistics
import sys

STEPS = 700
TERRAINS = 10
GUIDING = 80 * TERRAINS
ON_POLICY_PER_BATCH = 10 * TERRAINS
ITERATIONS = 10
# t-quantiles (two-sided 95%) for n − 1 degrees of freedom, as the grid report uses.
T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571}


def gps_step_range():
    """Rolled-out steps of a 10-terrain GPS cell: with no rejection, and with ten."""
    low = GUIDING + ON_POLICY_PER_BATCH * (1 + ITERATIONS)
    high = low + ON_POLICY_PER_BATCH * ITERATIONS
    return low * STEPS, high * STEPS


def interval(values):
    mean = statistics.fmean(values)
    if len(values) < 2:
        return dict(mean=mean, low=mean, high=mean, n=len(values))
    half = T95.get(len(values) - 1, 1.96) * statistics.stdev(values) / math.sqrt(len(values))
    return dict(mean=mean, low=max(0.0, mean - half), high=min(1.0, mean + half), n=len(values))


def record_run(run_dir, record):
    run_dir = pathlib.Path(run_dir)
    result = run_dir / "result.json"
    if not result.exists():
        raise SystemExit(f"{run_dir}: no result.json, so the run has not finished its budget")
    data = json.loads(result.read_text())
    for key in ("algo", "seed", "steps", "val_success", "test_success"):
        if key not in data:
            raise SystemExit(f"{result}: not a baselines result (no {key!r})")
    dest = record / "runs" / run_dir.name
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("result.json", "curve.jsonl"):
        if (run_dir / name).exists():
            shutil.copyfile(run_dir / name, dest / name)
    print(f"recorded {run_dir} in {dest}")


def read_runs(record):
    runs = []
    for d in sorted((record / "runs").glob("*/")):
        result = json.loads((d / "result.json").read_text())
        curve = []
        if (d / "curve.jsonl").exists():
            curve = [json.loads(line) for line in (d / "curve.jsonl").read_text().splitlines() if line]
        runs.append(dict(name=d.name, result=result, curve=curve))
    return runs


def read_gps(grid_results):
    data = json.loads(pathlib.Path(grid_results).read_text())
    by_network = {}
    for cell in data["cells"]:
        if cell["train_terrains"] != TERRAINS:
            continue
        units = "relu" if cell["architecture"].endswith("relu") else "softplus"
        network = cell["architecture"].rsplit("-", 1)[0]
        by_network.setdefault((network, units), []).append(cell)
    order = ["shallow50", "shallow100", "deep20", "deep50", "recurrent20", "recurrent50"]
    rows = []
    for (network, units), cells in sorted(
        by_network.items(), key=lambda kv: (order.index(kv[0][0]) if kv[0][0] in order else len(order), kv[0])
    ):
        rows.append(dict(
            network=network,
            units=units,
            seeds=sorted(c["seed"] for c in cells),
            train_success=interval([c["train_success"] for c in cells]),
            val_success=interval([c["val_success"] for c in cells]),
            test_success=interval([c["test_success"] for c in cells]),
        ))
    return rows


def read_ddp(path):
    if not path.exists():
        return None
    rows = json.loads(path.read_text())
    names = sorted(r["terrain"] for r in rows)
    expected = [f"train-{k:02}" for k in range(TERRAINS)]
    if names != expected:
        raise SystemExit(f"{path}: DDP steps for {names}, not the {TERRAINS} training terrains")
    if any(r.get("simulator_steps") is None for r in rows):
        raise SystemExit(f"{path}: a terrain's DDP came from the cache, so its steps were not counted")
    return sum(r["simulator_steps"] for r in rows)


def baseline_rows(runs):
    groups = {}
    for run in runs:
        r = run["result"]
        budget = r.get("budget", r["steps"])
        # Runs recorded before the return was a setting ran the paper's.
        reward = r.get("settings", {}).get("reward", "paper")
        groups.setdefault((r["algo"], reward, budget), []).append(run)
    rows = []
    for (algo, reward, budget), group in sorted(groups.items(), key=lambda g: (g[0][0], g[0][1] != "paper", g[0][1], g[0][2])):
        res = [g["result"] for g in group]
        rows.append(dict(
            algo=algo,
            reward=reward,
            budget=budget,
            steps=max(r["steps"] for r in res),
            seeds=sorted(r["seed"] for r in res),
            runs=[g["name"] for g in group],
            network=network_of(algo, res[0].get("settings", {})),
            val_success=interval([r["val_success"] for r in res]),
            test_success=interval([r["test_success"] for r in res]),
            wall_hours=statistics.median(r["wall_seconds"] for r in res) / 3600,
            cpu_hours=statistics.median(r["cpu_seconds"] for r in res) / 3600,
            peak_memory_gb=max(r["peak_memory_bytes"] for r in res) / 1e9,
        ))
    return rows


def network_of(algo, settings):
    """The baseline's policy network, as SB3 builds it from the run's settings."""
    from gps_biped.baselines import policy_kwargs

    layers = "-".join(str(n) for n in policy_kwargs(settings).get("net_arch", [64, 64]))
    units = "tanh" if algo == "ppo" else "ReLU"
    return f"MLP {layers} ({units})"


def fmt(i):
    if i["n"] < 2:
        return f"{i['mean']:.2f}"
    return f"{i['mean']:.2f} [{i['low']:.2f}, {i['high']:.2f}]"


def millions(steps):
    return f"{steps / 1e6:.2f} M"


def table(gps, rl, ddp_steps):
    low, high = gps_step_range()
    with_ddp = (
        f"{millions(low + ddp_steps)}–{millions(high + ddp_steps)}" if ddp_steps is not None else "not measured"
    )
    lines = [
        "| method | return | network | units | seeds | environment steps rolled out | steps with DDP's | validation success | test success | median wall / CPU time (h) | peak memory (GB) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for g in gps:
        lines.append(
            f"| GPS | paper | {g['network']} | {g['units']} | {len(g['seeds'])} | {millions(low)}–{millions(high)} | {with_ddp} "
            f"| {fmt(g['val_success'])} | {fmt(g['test_success'])} | [paper grid](../paper-grid/table.md) | |"
        )
    for r in rl:
        lines.append(
            f"| {r['algo'].upper()} | {r['reward']} | {r['network']} | | {len(r['seeds'])} | {millions(r['steps'])} | {millions(r['steps'])} "
            f"| {fmt(r['val_success'])} | {fmt(r['test_success'])} | {r['wall_hours']:.2f} / {r['cpu_hours']:.2f} "
            f"| {r['peak_memory_gb']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def chart(gps, rl_runs, rl, ddp_steps, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 5.5))
    low, high = gps_step_range()
    mid = math.sqrt(low * high)
    networks = sorted({g["network"] for g in gps}, key=[g["network"] for g in gps].index)
    for g in gps:
        y = g["test_success"]["mean"]
        color = f"C{networks.index(g['network'])}"
        marker = "o" if g["units"] == "softplus" else "s"
        ax.errorbar([mid], [y], xerr=[[mid - low], [high - mid]], fmt=marker, color=color, alpha=0.8,
                    capsize=2, label=f"GPS {g['network']} {g['units']}")
        if ddp_steps is not None:
            shifted = math.sqrt((low + ddp_steps) * (high + ddp_steps))
            ax.plot([shifted], [y], marker, color=color, mfc="none", alpha=0.8)
    colors = {"ppo": "black", "tqc": "tab:red"}
    for run in rl_runs:
        algo = run["result"]["algo"]
        paper = run["result"].get("settings", {}).get("reward", "paper") == "paper"
        xs = [p["steps"] for p in run["curve"]]
        ys = [p["val_success"] for p in run["curve"]]
        ax.plot(xs, ys, "-" if paper else "--", color=colors.get(algo, "gray"), alpha=0.6, lw=1)
    for r in rl:
        ax.plot([r["steps"]], [r["test_success"]["mean"]], "*" if r["reward"] == "paper" else "P", ms=14,
                color=colors.get(r["algo"], "gray"),
                label=f"{r['algo'].upper()}, {r['reward']} return, at {millions(r['steps'])} ({len(r['seeds'])} seed(s))")
    ax.set_xscale("log")
    ax.set_xlabel("environment steps (GPS: filled = rolled out, hollow = with DDP's simulator steps)")
    ax.set_ylabel("success rate (lines: baselines' validation curves)")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title("GPS (10 training terrains) against PPO and TQC on the same terrains")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5), title="test success (GPS: 3 seeds)",
              title_fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    for ext in ("png", "svg"):
        fig.savefig(out / f"chart.{ext}", dpi=110)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m gps_biped.compare", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--record", default="experiments/results/rl-baselines", type=pathlib.Path)
    parser.add_argument("--gps", default="experiments/results/paper-grid/results.json")
    parser.add_argument("--add", action="append", default=[], metavar="RUN_DIR",
                        help="record a finished baselines run first")
    parser.add_argument("--no-chart", action="store_true")
    args = parser.parse_args(argv)
    for run_dir in args.add:
        record_run(run_dir, args.record)
    runs = read_runs(args.record)
    gps = read_gps(args.gps)
    ddp_steps = read_ddp(args.record / "ddp-steps.json")
    rl = baseline_rows(runs)
    low, high = gps_step_range()
    results = dict(
        gps=dict(cells=gps, rolled_out_steps=dict(low=low, high=high), ddp_simulator_steps=ddp_steps,
                 source=args.gps),
        baselines=rl,
    )
    args.record.mkdir(parents=True, exist_ok=True)
    (args.record / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (args.record / "table.md").write_text(table(gps, rl, ddp_steps))
    if not args.no_chart:
        chart(gps, runs, rl, ddp_steps, args.record)
    print(f"{len(runs)} baseline runs and {len(gps)} GPS networks compared in {args.record}")


if __name__ == "__main__":
    sys.exit(main())
