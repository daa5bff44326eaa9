#!/usr/bin/env bash
# end-to-end.sh [CONFIG]: issue 27's end-to-end timing of one training (default
# deep50.toml), as its goal states it: DDP cached, θ⁰ fitted, nothing else running.
# - The grid's workers, if any, are paused for the run and resumed after (also on ^C).
# - An untimed run of the config up to θ⁰ (`--iterations 0`) fills the cache with its
#   DDP distributions and guiding samples; the timed run reads them through hard links
#   in a fresh cache directory without the θ⁰ fits, so θ⁰ is fitted again.
# - `bench sim` before and after gives the day's speed, and the JSON on the last line
#   scales the wall time to a normal day (170 simulated s per wall s), as the issues do.
# TRAIN and BENCH name the binaries (default target/release/*, built if missing). The
# runs' logs and checkpoints stay under runs/ and models/ (e2e-*), outside git.
set -euo pipefail
cd "$(dirname "$0")/../.."
config=${1:-deep50.toml}
TRAIN=${TRAIN:-target/release/train} BENCH=${BENCH:-target/release/bench}
for b in "$TRAIN" "$BENCH"; do
    [[ -x "$b" ]] || cargo build --release --bin "$(basename "$b")"
done
command -v /usr/bin/time >/dev/null || { echo "end-to-end.sh needs GNU time (/usr/bin/time; Debian's package 'time')" >&2; exit 1; }

cache=runs/cache/ddp
mkdir -p runs
# The config's DDP distributions and guiding samples, by train itself (untimed):
# `--iterations 0` stops after θ⁰, and finds whatever the cache already holds.
warm=e2e-warm-$(date -u +%Y%m%dT%H%M%S)
"$TRAIN" --config "$config" --iterations 0 --out "$warm" --cache-dir "$cache" > "runs/$warm.log" 2>&1 \
    || { echo "the untimed run that fills the cache failed: runs/$warm.log" >&2; tail -n 5 "runs/$warm.log" >&2; exit 1; }

pause=experiments/grids/workers/pause.sh
fresh=
resume() { [[ -n $fresh ]] && rm -rf "$fresh"; [[ -x $pause ]] && $pause CONT; }
trap resume EXIT
[[ -x $pause ]] && $pause STOP

sim() { "$BENCH" sim | tail -n 1 | python3 -c 'import json,sys; print(json.load(sys.stdin)["simulated_seconds_per_second"])'; }
before=$(sim)
run=e2e-$(date -u +%Y%m%dT%H%M%S)
fresh=runs/e2e-cache-$run
mkdir -p "$fresh"
# Hard links: the same bytes, no copy; the θ⁰ fits (initializations/) stay out.
find "$cache" -maxdepth 1 -name '*.json' -exec ln {} "$fresh/" \;
[[ -d $cache/guiding-samples ]] && cp -al "$cache/guiding-samples" "$fresh/"
timing=runs/$run.time
/usr/bin/time -v -o "$timing" "$TRAIN" --config "$config" --out "$run" --cache-dir "$fresh" > "runs/$run.log" 2>&1
after=$(sim)
python3 - "$timing" "runs/$run.log" "$before" "$after" "$config" <<'PY'
import json, re, sys
timing, log, before, after, config = sys.argv[1:]
t = open(timing).read()
field = lambda name: re.search(re.escape(name) + r": (.+)", t)[1].strip()
wall = field("Elapsed (wall clock) time (h:mm:ss or m:ss)").split(":")
seconds = sum(float(x) * 60 ** i for i, x in enumerate(reversed(wall)))
cpu = float(field("User time (seconds)")) + float(field("System time (seconds)"))
peak = int(field("Maximum resident set size (kbytes)")) * 1024
result = json.loads(open(log).read().strip().splitlines()[-1])
day = (float(before) + float(after)) / 2
print(json.dumps({
    "bench": "end-to-end", "config": config, "seconds": seconds, "cpu_seconds": cpu,
    "peak_memory_bytes": peak, "bench_sim_before": float(before), "bench_sim_after": float(after),
    "seconds_at_normal_day": seconds * day / 170.0,
    "train_success": result["train_success"], "val_success": result["val_success"],
    "test_success": result["test_success"], "log": log,
}))
PY
