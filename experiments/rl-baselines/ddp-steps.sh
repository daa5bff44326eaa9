#!/usr/bin/env bash
# DDP's cost in simulation on the 10 training terrains, for GPS's second step count in
# the comparison with PPO and TQC (python -m gps_biped.compare): `ddp` recomputes each
# terrain's distribution (--no-cache) with the configs' settings (temperature 10⁻²; the
# rest are ddp's defaults, which are the configs': `ddp --terrain train-00 --temperature 1e-2`
# finds the training runs' cached distribution) and counts every control step it
# simulates. Writes experiments/results/rl-baselines/ddp-steps.json. 115 500–151 900 steps
# a terrain, 1.37 M in all: 14–22 s a terrain on two threads with nothing else running
# (`bench sim` ≈ 77, a slow day; experiments/bench/README.md#scoring-stops-early).
set -euo pipefail
cd "$(dirname "$0")/../.."
DDP=${DDP:-target/release/ddp}
[ -x "$DDP" ] || cargo build --release --bin ddp
OUT=experiments/results/rl-baselines/ddp-steps.json
TMP=$(mktemp)
trap 'rm -f "$TMP"' EXIT
for k in 00 01 02 03 04 05 06 07 08 09; do
    "$DDP" --terrain "train-$k" --temperature 1e-2 --samples 1 --no-cache | tail -n 1 >> "$TMP"
    echo "train-$k: $(tail -n 1 "$TMP" | python3 -c 'import json,sys; print(json.load(sys.stdin)["simulator_steps"], "steps")')" >&2
done
mkdir -p "$(dirname "$OUT")"
python3 -c 'import json,sys; rows=[json.loads(l) for l in open(sys.argv[1])]; json.dump(rows, open(sys.argv[2],"w"), indent=1); print(sum(r["simulator_steps"] for r in rows), "simulator steps in all")' "$TMP" "$OUT"
