#!/usr/bin/env python3
"""The table of experiments/ddp/kl-mode.sh's records, terrain by terrain: steps
accepted, the starting law's and the result's out-of-sample success and mean return, the
paired gain with its standard error, and SIMBICON's own under the same noise. Writes
experiments/results/ddp/kl-mode/table.md and prints it."""
import json
import os

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
DIR = os.path.join(ROOT, "experiments", "results", "ddp", "kl-mode")


def main():
    rows, raised, walk_ok, done = [], 0, 0, 0
    gains, rates = [], []
    for n in range(10):
        t = f"train-0{n}"
        path = os.path.join(DIR, f"{t}.json")
        if not os.path.exists(path):
            continue
        r = json.load(open(path))
        k = r["kl"]
        g = k["paired_gain"]
        done += 1
        up = g["mean"] > 0
        raised += up
        walk_ok += r["sample_success_rate"] >= 0.95
        gains.append(g["mean"])
        rates.append(r["sample_success_rate"])
        rows.append(
            f"| {t} | {k['accepted_steps']} | {k['start_sample_success_rate']:.3f} / "
            f"{k['start_sample_mean_return']:.0f} | {r['sample_success_rate']:.3f} / "
            f"{r['sample_mean_return']:.0f} | {g['mean']:+.0f} ± {g['standard_error']:.0f} | "
            f"{r['demo_sample_success_rate']:.3f} / {r['demo_sample_mean_return']:.0f} |"
        )
    head = [
        "| terrain | steps accepted | start: walked / mean return | KL mode: walked / mean return | paired gain ± s.e. | SIMBICON itself: walked / mean return |",
        "|---|---|---|---|---|---|",
    ]
    foot = []
    if done:
        foot = [
            "",
            f"{done} terrains: the noisy return rises on {raised}; the result's samples walk "
            f"≥ 0.95 on {walk_ok}; mean paired gain {sum(gains) / done:+.0f}, mean success "
            f"{sum(rates) / done:.3f}.",
        ]
    text = "\n".join(head + rows + foot) + "\n"
    with open(os.path.join(DIR, "table.md"), "w") as f:
        f.write(text)
    print(text, end="")


if __name__ == "__main__":
    main()
