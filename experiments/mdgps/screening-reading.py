#!/usr/bin/env python3
"""The numbers of the MDGPS screening's reading (experiments/results/mdgps/README.md#screening),
from the records of grids/mdgps-screening.toml, mdgps-verify.toml and mdgps-memory.toml:
each setting's cells paired with the MDGPS grid's cell of the same network and seed (the
same θ⁰, `[mdgps]`'s defaults) and with that cell's IS-GPS twin in the failure-aware grid.
Per setting: the cells' train / validation / test against the defaults', the IS-GPS
twins' and θ⁰'s, the paired mean differences with 95% Student-t intervals (as the grid
report's), the on-policy samples, the median seconds of an iteration and what the
setting's own curves say (steps rejected by the check, the step rule's multipliers).
Prints markdown:
    python3 experiments/mdgps/screening-reading.py
"""
import json
import os
import statistics as st

from importlib.machinery import SourceFileLoader

HERE = os.path.dirname(os.path.abspath(__file__))
grid = SourceFileLoader("grid_reading", os.path.join(HERE, "grid-reading.py")).load_module()
RES, NAMES, interval, metrics = grid.RES, grid.NAMES, grid.interval, grid.metrics

RECORDS = [("screening", "n10"), ("screening", "step-rule"), ("screening", "adam"),
           ("verify", "verify"), ("verify", "verify-adam"), ("memory", "memory")]
# The networks the settings were screened on, at seed 0; the check, chosen on them, then
# ran on the other eight and on two more seeds of deep 50 and recurrent 50, whose pairs
# judge the choice without its selection.
SCREENED = {"deep50", "rnn20", "shallow50", "deep50-relu"}


def cells(record):
    path = os.path.join(RES, "mdgps", record, "results.json")
    return json.load(open(path))["cells"] if os.path.exists(path) else []


def main():
    default = {(c["variant"]["base"], c["seed"]): c
               for c in cells("grid") if c["variant"]["label"] == "mdgps"}
    fa = json.load(open(os.path.join(RES, "failure-aware", "results.json")))
    twins = {(c["variant"]["base"], c["seed"]): c for c in fa["cells"]}
    summary = []
    for record, label in RECORDS:
        mine = [c for c in cells(record) if c["variant"]["label"] == label]
        pairs = [(c, default[k], twins[k]) for c in mine
                 if (k := (c["variant"]["base"], c["seed"])) in default and k in twins]
        if not pairs:
            continue
        print(f"### {label} ({len(pairs)} pairs)\n")
        print("| network | seed | θ⁰ train / val / test | defaults | IS-GPS twin | this setting | iteration s (median) this / defaults | on-policy samples this / defaults |")
        print("|---|---|---|---|---|---|---|---|")
        rejected, steps, multipliers = 0, 0, []
        all_it, all_dit = [], []
        for c, d, t in pairs:
            z = c["initial_success"]
            rate = lambda x: f"{x['train_success']:.2f} / {x['val_success']:.2f} / {x['test_success']:.2f}"
            rows = metrics(os.path.join(RES, "mdgps", record, "cells", c["id"]))
            drows = metrics(os.path.join(RES, "mdgps", "grid", "cells", d["id"]))
            it = grid.iteration_seconds(rows, True)
            dit = grid.iteration_seconds(drows, True)
            all_it += it
            all_dit += dit
            for r in rows:
                if r.get("step", 0) > 0:
                    steps += 1
                    rejected += r.get("mdgps/rejected", 0) > 0
                    multipliers += [v for k, v in r.items() if k.startswith("mdgps/multiplier/")]
            print(f"| {NAMES[c['variant']['base']]} | {c['seed']} | {z['train']:.2f} / {z['val']:.2f} / {z['test']:.2f} "
                  f"| {rate(d)} | {rate(t)} | {rate(c)} | {st.median(it):.0f} / {st.median(dit):.0f} "
                  f"| {c['on_policy_samples']} / {d['on_policy_samples']} |")
        print()
        diff = lambda key, other: [c[key] - o[key] for c, o in other]
        vs_default = [(c, d) for c, d, _ in pairs]
        vs_twin = [(c, t) for c, _, t in pairs]
        own = [(c, {k + "_success": v for k, v in c["initial_success"].items()}) for c, _, _ in pairs]
        print("| Δ (paired) | train | validation | test |\n|---|---|---|---|")
        for name, other in [("this − defaults", vs_default), ("this − IS-GPS", vs_twin), ("this − θ⁰", own)]:
            print(f"| {name} | {interval(diff('train_success', other))} | {interval(diff('val_success', other))} | {interval(diff('test_success', other))} |")
        print()
        if any("mdgps/rejected" in r for c, _, _ in pairs
               for r in metrics(os.path.join(RES, "mdgps", record, "cells", c["id"]))):
            print(f"steps rejected by the check: {rejected} of {steps}\n")
            # What the C-step's model predicts a step gains per trial (the mean over the
            # terrains that stepped) against what the check's paired trials showed.
            both = [(r["mdgps/predicted_gain"], r["mdgps/check_gain"]) for c, _, _ in pairs
                    for r in metrics(os.path.join(RES, "mdgps", record, "cells", c["id"]))
                    if "mdgps/check_gain" in r and "mdgps/predicted_gain" in r]
            print(f"gain per trial over {len(both)} checked steps: predicted {st.mean(p for p, _ in both):.0f} "
                  f"(median {round(st.median(p for p, _ in both))}), shown by the check {round(st.mean(g for _, g in both))} "
                  f"(median {round(st.median(g for _, g in both))})\n")
        if label == "verify-adam":
            # Does the Adam S-step add to the check? Against the check's cell of the
            # same network and seed.
            checked = {(c["variant"]["base"], c["seed"]): c
                       for c in cells("verify") if c["variant"]["label"] == "verify"}
            both = [(c, checked[k]) for c, _, _ in pairs if (k := (c["variant"]["base"], c["seed"])) in checked]
            print(f"against the check alone over {len(both)} pairs: train {interval(diff('train_success', both))}, "
                  f"validation {interval(diff('val_success', both))}, test {interval(diff('test_success', both))}\n")
        if label == "memory":
            # What the C-step's model promises in the larger state.
            for c, d, _ in pairs:
                def mean_of(rec, cell, key):
                    xs = [r[key] for r in metrics(os.path.join(RES, "mdgps", rec, "cells", cell["id"])) if key in r]
                    return st.mean(xs)
                print(f"{NAMES[c['variant']['base']]}: the C-step's predicted gain per terrain {mean_of(record, c, 'mdgps/predicted_gain'):.4g} "
                      f"and η {mean_of(record, c, 'mdgps/eta'):.4g}, against the defaults' "
                      f"{mean_of('grid', d, 'mdgps/predicted_gain'):.4g} and {mean_of('grid', d, 'mdgps/eta'):.4g}\n")
        if multipliers:
            print(f"the step rule's multipliers: median {st.median(multipliers):.2f}, "
                  f"at the floor 0.5 {sum(m <= 0.5 for m in multipliers)} and at the ceiling 3 "
                  f"{sum(m >= 3 for m in multipliers)} of {len(multipliers)}\n")
        # The curve: validation success over θ⁰ after each iteration, this setting's and
        # the defaults' on the same pairs.
        curve = {}
        for c, d, _ in pairs:
            z = c["initial_success"]["val"]
            for side, rec, cell in (("this", record, c), ("defaults", "grid", d)):
                for r in metrics(os.path.join(RES, "mdgps", rec, "cells", cell["id"])):
                    curve.setdefault(r.get("step", 0), {"this": [], "defaults": []})[side].append(
                        r["eval/val_success"] - z)
        print("| after iteration | " + " | ".join(str(k) for k in sorted(curve)) + " |")
        print("|---" * (len(curve) + 1) + "|")
        for side in ("this", "defaults"):
            print(f"| validation − θ⁰, {side} | " + " | ".join(
                f"{st.mean(curve[k][side]):+.2f}" if curve[k][side] else "–" for k in sorted(curve)) + " |")
        print()
        for base in ("deep50", "rnn50"):
            ps = sorted((p for p in pairs if p[0]["variant"]["base"] == base), key=lambda p: p[0]["seed"])
            if len(ps) > 1:
                mean = lambda i, key: st.mean(p[i][key] for p in ps)
                print(f"{NAMES[base]} over {len(ps)} seeds: validation {mean(0, 'val_success'):.2f}, "
                      f"test {mean(0, 'test_success'):.2f} "
                      f"({' / '.join('%.2f' % p[0]['test_success'] for p in ps)}); the defaults' test "
                      f"{mean(1, 'test_success'):.2f}, the IS-GPS twins' {mean(2, 'test_success'):.2f}\n")
        cost = (f"{st.mean(c['on_policy_samples'] for c, _, _ in pairs) * grid.STEPS / 1e6:.2f} / "
                f"{st.mean(d['on_policy_samples'] for _, d, _ in pairs) * grid.STEPS / 1e6:.2f} / "
                f"{st.mean(t['on_policy_samples'] for _, _, t in pairs) * grid.STEPS / 1e6:.2f}",
                f"{st.median(all_it):.0f} / {st.median(all_dit):.0f}")
        summary.append((label, len(pairs), diff("val_success", vs_default), diff("val_success", vs_twin),
                        diff("test_success", vs_default), cost))
        fresh = [p for p in pairs if not (p[0]["variant"]["base"] in SCREENED and p[0]["seed"] == 0)]
        if label == "verify" and fresh:
            d8 = [(c, d) for c, d, _ in fresh]
            t8 = [(c, t) for c, _, t in fresh]
            summary.append((f"{label}, the {len(fresh)} pairs it was not chosen on", len(fresh),
                            diff("val_success", d8), diff("val_success", t8), diff("test_success", d8), None))
    print("| setting | pairs | validation − defaults | validation − IS-GPS | test − defaults "
          "| on-policy steps per cell, this / defaults / IS-GPS (M) | iteration s, this / defaults (median) |")
    print("|---|---|---|---|---|---|---|")
    for label, n, v, vt, t, cost in summary:
        steps, seconds = cost or ("", "")
        print(f"| {label} | {n} | {interval(v)} | {interval(vt)} | {interval(t)} | {steps} | {seconds} |")


if __name__ == "__main__":
    main()
