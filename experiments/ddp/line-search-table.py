#!/usr/bin/env python3
"""The table of experiments/ddp/line-search.sh's records, terrain by terrain under each
return: steps accepted, whether one raised the noisy return with no success lost, the
candidates tried and why the others failed, and the guiding samples' success. Writes
experiments/results/ddp/line-search/table.md and prints it."""
import json
import os
import sys

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
DIR = os.path.join(ROOT, "experiments", "results", "ddp", "line-search")


def why_rejected(c):
    if c["actual"] is None:
        return "blew up"
    if c["actual"] <= 0:
        return "noise-free return fell"
    if c["noisy_change"] is None and c["successes_lost"] is None:
        return "not scored"
    if (c["successes_lost"] or 0) > 0:
        return "lost successes"
    return "noisy return fell"


def main():
    rows, summary = [], {}
    for ret in ("paper", "failure-aware"):
        good = done = 0
        walks = []
        for n in range(10):
            t = f"train-0{n}"
            path = os.path.join(DIR, f"{ret}-{t}.json")
            if not os.path.exists(path):
                continue
            r = json.load(open(path))
            cands = r.get("candidates") or []
            taken = [c for c in cands if c["accepted"]]
            improving = [c for c in taken if (c["noisy_change"] or 0) > 0 and (c["successes_lost"] or 0) <= 0]
            reasons = {}
            for c in cands:
                if not c["accepted"]:
                    k = why_rejected(c)
                    reasons[k] = reasons.get(k, 0) + 1
            best = max(improving, key=lambda c: c["noisy_change"], default=None)
            done += 1
            good += bool(improving)
            walks.append(r["sample_success_rate"])
            rows.append("| {} | {} | {} | {} | {} | {} | {:.3f} (SIMBICON {:.3f}) | {:.0f} → {:.0f} | {:.0f} |".format(
                ret, t, r["accepted_steps"],
                "yes: +{:.1f} (μ {:.3g}, α {:.3g})".format(best["noisy_change"], best["mu"], best["alpha"]) if best else "no",
                len(cands), ", ".join(f"{v} {k}" for k, v in sorted(reasons.items())) or "–",
                r["sample_success_rate"], r["demo_sample_success_rate"],
                r["demo_return"], r["ddp_return"], r["seconds"]))
        if done:
            summary[ret] = (good, done, min(walks), sum(walks) / len(walks))
    head = ("| return | terrain | steps accepted | a step raising the noisy return, no success lost | "
            "candidates | the others | guiding samples walk | noise-free return, demo → DDP | seconds |\n"
            "|---|---|---|---|---|---|---|---|---|")
    lines = [head] + rows + [""]
    for ret, (good, done, lo, mean) in summary.items():
        lines.append(f"- {ret}: an improving step on {good} of {done} terrains; the guiding "
                     f"samples walk {mean:.3f} on average, {lo:.3f} at least.")
    text = "\n".join(lines) + "\n"
    os.makedirs(DIR, exist_ok=True)
    open(os.path.join(DIR, "table.md"), "w").write(text)
    sys.stdout.write(text)


if __name__ == "__main__":
    main()
