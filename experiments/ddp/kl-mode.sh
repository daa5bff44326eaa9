#!/usr/bin/env bash
# DDP's KL mode (issue 46, item 7) on the 10 training terrains under the failure-aware
# return: from each terrain's cached distribution (SIMBICON's offset law at the training
# configs' temperature), KL-bounded steps from the law's own noisy samples; the start and
# the result then drawn 40 times each on the same out-of-sample noise. One run per
# terrain, skipped when its record exists, so the script resumes where it was stopped:
#   experiments/ddp/kl-mode.sh [DDP_BINARY]      (default target/release/ddp)
# writes experiments/results/ddp/kl-mode/<terrain>.json (ddp's JSON line), then the table:
#   python3 experiments/ddp/kl-mode-table.py
set -euo pipefail
cd "$(dirname "$0")/../.."
DDP=${1:-target/release/ddp}
[ -x "$DDP" ] || cargo build --release --bin ddp
out=experiments/results/ddp/kl-mode
mkdir -p "$out" runs/logs
for n in 0 1 2 3 4 5 6 7 8 9; do
  t=train-0$n
  rec="$out/$t.json"
  [ -s "$rec" ] && continue
  "$DDP" --terrain "$t" --temperature 0.01 --samples 40 --failure-aware \
    --kl-rounds 10 --kl-samples 40 --kl-epsilon 0.01 > "runs/logs/ddp-kl-mode-$t.log" 2>&1
  tail -1 "runs/logs/ddp-kl-mode-$t.log" > "$rec.new" && mv "$rec.new" "$rec"
  echo "$t done"
done
python3 experiments/ddp/kl-mode-table.py
