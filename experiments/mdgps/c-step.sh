#!/usr/bin/env bash
# c-step.sh [BENCH]: `bench mdgps` on the DAgger-recipe deep 50 reference model's own samples on the 10
# training terrains, at three prior strengths: the fitted dynamics' held-out error, the
# policy linearization's residual and the KL-bounded C-step at three bounds. One JSON
# line per terrain and strength in experiments/results/mdgps/c-step/; then the table.
set -euo pipefail
cd "$(dirname "$0")/../.."
BENCH=${1:-target/release/bench}
[ -x "$BENCH" ] || cargo build --release --bin bench
out=experiments/results/mdgps/c-step
mkdir -p "$out"
for strength in 1 5 20; do
  for n in 0 1 2 3 4 5 6 7 8 9; do
    t=train-0$n
    rec="$out/$t-prior-$strength.json"
    [ -s "$rec" ] && continue
    "$BENCH" mdgps --checkpoint models/reference/deep50/best.bpk --terrain "$t" --samples 20 --held-out 10 --strength "$strength" \
      --epsilon 0.1 --epsilon 1 --epsilon 10 | tail -1 > "$rec.new" && mv "$rec.new" "$rec"
  done
done
python3 experiments/mdgps/c-step-table.py
