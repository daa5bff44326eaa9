#!/usr/bin/env python3
"""The numbers of the MDGPS grid's reading (experiments/results/mdgps/README.md#grid),
from its record and its failure-aware twins': per network over its seeds, success on
validation and test for MDGPS, its IS-GPS twin (same θ⁰) and θ⁰; the on-policy
simulator steps, an iteration's seconds and the core-hours per cell; each goal of issue
46 against them; and the curves' summary (θ's validation success after each iteration,
its own samples' success, the S-step's loss). Prints markdown:
    python3 experiments/mdgps/grid-reading.py
"""
import json
import math
import os
import statistics as st

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
RES = os.path.join(ROOT, "experiments", "results")
STEPS = 700  # control steps per trial

NAMES = {
    "shallow50": "shallow 50", "shallow50-relu": "shallow 50 ReLU",
    "shallow100": "shallow 100", "shallow100-relu": "shallow 100 ReLU",
    "deep20": "deep 20", "deep20-relu": "deep 20 ReLU",
    "deep50": "deep 50", "deep50-relu": "deep 50 ReLU",
    "rnn20": "recurrent 20", "rnn20-relu": "recurrent 20 ReLU",
    "rnn50": "recurrent 50", "rnn50-relu": "recurrent 50 ReLU",
}
# Student's t 97.5% quantiles as the grid's report tabulates them (src/grid/interval.rs):
# to 20 degrees of freedom, then 2.09, which errs wide.
T95 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
       2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086]


def interval(xs):
    n = len(xs)
    m = sum(xs) / n
    if n < 2:
        return f"{m:+.3f}"
    t = T95[n - 2] if n - 1 <= len(T95) else 2.09
    h = t * st.stdev(xs) / math.sqrt(n)
    return f"{m:+.3f} [{m - h:+.3f}, {m + h:+.3f}]"


def metrics(cell_dir):
    with open(os.path.join(cell_dir, "metrics.jsonl")) as f:
        return [json.loads(l) for l in f if l.strip()]


def iteration_seconds(rows, mdgps):
    out = []
    for r in rows:
        if r.get("step", 0) == 0:
            continue
        if mdgps:
            if "time/iteration_seconds" in r:
                out.append(r["time/iteration_seconds"])
        elif "time/optimize_seconds" in r:
            out.append(sum(r.get(k, 0.0) for k in (
                "time/sample_seconds", "time/optimize_seconds", "time/adaptive_seconds")))
    return out


def main():
    md = json.load(open(os.path.join(RES, "mdgps", "grid", "results.json")))
    fa = json.load(open(os.path.join(RES, "failure-aware", "results.json")))
    twins = {(c["variant"]["base"], c["seed"]): c for c in fa["cells"]}
    cells = [c for c in md["cells"] if c["variant"]["label"] == "mdgps"]
    pairs = [(c, twins[(c["variant"]["base"], c["seed"])]) for c in cells
             if (c["variant"]["base"], c["seed"]) in twins]
    print(f"{len(pairs)} pairs of {len(cells)} MDGPS cells\n")

    def d(key, sub=None):
        if sub is None:
            return [c[key] - t[key] for c, t in pairs]
        return [c[key] - c["initial_success"][sub] for c, t in pairs]

    print("| Δ | train | validation | test |\n|---|---|---|---|")
    print(f"| MDGPS − IS-GPS | {interval(d('train_success'))} | {interval(d('val_success'))} | {interval(d('test_success'))} |")
    print(f"| MDGPS − θ⁰ | {interval(d('train_success', 'train'))} | {interval(d('val_success', 'val'))} | {interval(d('test_success', 'test'))} |")
    print(f"| IS-GPS − θ⁰ | {interval([t['train_success'] - t['initial_success']['train'] for c, t in pairs])} | {interval([t['val_success'] - t['initial_success']['val'] for c, t in pairs])} | {interval([t['test_success'] - t['initial_success']['test'] for c, t in pairs])} |")
    print()

    print("| network | seeds | MDGPS val / test | IS-GPS val / test | θ⁰ val / test | on-policy steps MDGPS / IS (M) | iteration s MDGPS / IS (median) | core-hours MDGPS / IS |")
    print("|---|---|---|---|---|---|---|---|")
    rows_md, rows_is, all_md_it, all_is_it = [], [], [], []
    for base in NAMES:
        ps = [(c, t) for c, t in pairs if c["variant"]["base"] == base]
        if not ps:
            continue
        mean = lambda xs: sum(xs) / len(xs)
        mv = mean([c["val_success"] for c, _ in ps]); mt = mean([c["test_success"] for c, _ in ps])
        iv = mean([t["val_success"] for _, t in ps]); it = mean([t["test_success"] for _, t in ps])
        zv = mean([c["initial_success"]["val"] for c, _ in ps]); zt = mean([c["initial_success"]["test"] for c, _ in ps])
        ms = mean([c["on_policy_samples"] * STEPS for c, _ in ps]) / 1e6
        is_ = mean([t["on_policy_samples"] * STEPS for _, t in ps]) / 1e6
        mit, iit = [], []
        for c, t in ps:
            mit += iteration_seconds(metrics(os.path.join(RES, "mdgps", "grid", "cells", c["id"])), True)
            iit += iteration_seconds(metrics(os.path.join(RES, "failure-aware", "cells", t["id"])), False)
        all_md_it += mit; all_is_it += iit
        mh = mean([c["cpu_seconds"] for c, _ in ps]) / 3600; ih = mean([t["cpu_seconds"] for _, t in ps]) / 3600
        print(f"| {NAMES[base]} | {len(ps)} | {mv:.2f} / {mt:.2f} | {iv:.2f} / {it:.2f} | {zv:.2f} / {zt:.2f} | {ms:.2f} / {is_:.2f} | {st.median(mit):.0f} / {st.median(iit):.0f} | {mh:.3f} / {ih:.3f} |")
    print()
    ms = [c["on_policy_samples"] * STEPS for c, _ in pairs]
    is_ = [t["on_policy_samples"] * STEPS for _, t in pairs]
    print(f"on-policy steps per cell: MDGPS {st.mean(ms)/1e6:.2f} M, IS-GPS {st.mean(is_)/1e6:.2f} M; "
          f"Δ {interval([(a - b) / 1e6 for a, b in zip(ms, is_)])} M")
    print(f"iteration seconds (median over all iterations of all cells): MDGPS {st.median(all_md_it):.1f}, IS-GPS {st.median(all_is_it):.1f}")
    print(f"core-hours per cell: MDGPS {st.mean([c['cpu_seconds'] for c, _ in pairs])/3600:.3f}, IS-GPS {st.mean([t['cpu_seconds'] for _, t in pairs])/3600:.3f}")
    for base in ("deep50", "rnn50"):
        ps = [c for c, _ in pairs if c["variant"]["base"] == base]
        if ps:
            print(f"{NAMES[base]} test over {len(ps)} seeds: {st.mean([c['test_success'] for c in ps]):.2f} "
                  f"({' / '.join('%.2f' % c['test_success'] for c in sorted(ps, key=lambda c: c['seed']))})")
    print()

    # The curves: after each iteration, θ's validation success, its own samples' success
    # on the training terrains, the S-step's loss ratio and the guard's undos.
    by_it = {}
    undone = 0
    for c, _ in pairs:
        for r in metrics(os.path.join(RES, "mdgps", "grid", "cells", c["id"])):
            k = r.get("step", 0)
            slot = by_it.setdefault(k, {"val": [], "train": [], "own": [], "loss": []})
            slot["val"].append(r["eval/val_success"] - c["initial_success"]["val"])
            slot["train"].append(r["eval/train_success"] - c["initial_success"]["train"])
            if "mdgps/on_policy_success" in r:
                slot["own"].append(r["mdgps/on_policy_success"])
            if r.get("mdgps/s_step_initial_loss"):
                slot["loss"].append(r["mdgps/s_step_final_loss"] / r["mdgps/s_step_initial_loss"])
            undone += r.get("mdgps/undone", 0) > 0
    print("| after iteration | θ − θ⁰ train | θ − θ⁰ validation | own samples walk (before the step) | S-step final / initial loss |")
    print("|---|---|---|---|---|")
    for k in sorted(by_it):
        s = by_it[k]
        own = f"{st.mean(s['own']):.3f}" if s["own"] else "–"
        loss = f"{st.mean(s['loss']):.3f}" if s["loss"] else "–"
        print(f"| {k} | {st.mean(s['train']):+.3f} | {st.mean(s['val']):+.3f} | {own} | {loss} |")
    print(f"\nsteps undone by the guard: {undone} in {len(pairs)} cells")

    # Early stopping on validation: each cell's θ after the iteration whose validation
    # success is highest (the earliest of ties), judged on test only.
    stop_test, stop_it = [], []
    for c, t in pairs:
        rows = metrics(os.path.join(RES, "mdgps", "grid", "cells", c["id"]))
        best = max(rows, key=lambda r: (r["eval/val_success"], -r.get("step", 0)))
        stop_it.append(best.get("step", 0))
        stop_test.append((best["eval/test_success"], t["test_success"], c["initial_success"]["test"]))
    print(f"\nstopped at the best validation iteration (median {st.median(stop_it)}; at 0 in "
          f"{sum(1 for k in stop_it if k == 0)} of {len(stop_it)}): test − IS-GPS "
          f"{interval([a - b for a, b, _ in stop_test])}, test − θ⁰ {interval([a - z for a, _, z in stop_test])}")

    paper = [c for c in md["cells"] if c["variant"]["label"] == "mdgps-paper-return"]
    for c in paper:
        twin = next((x for x in cells if x["variant"]["base"] == c["variant"]["base"] and x["seed"] == c["seed"]), None)
        print(f"paper return: {c['id']} {c['train_success']:.2f}/{c['val_success']:.2f}/{c['test_success']:.2f}"
              + (f"; failure-aware twin {twin['train_success']:.2f}/{twin['val_success']:.2f}/{twin['test_success']:.2f}" if twin else ""))


if __name__ == "__main__":
    main()
