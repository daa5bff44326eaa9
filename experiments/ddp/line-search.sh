#!/usr/bin/env bash
# DDP's interpolated line search (α moves the whole law; α → 0 is the incumbent) on the
# 10 training terrains, under the paper's return and the failure-aware one, every
# line-search candidate logged. One run per (return, terrain), each skipped when its
# record exists, so the script resumes where it was stopped:
#   experiments/ddp/line-search.sh [DDP_BINARY]      (default target/release/ddp)
# writes experiments/results/ddp/line-search/<return>-<terrain>.json (ddp's JSON line:
# accepted steps, candidates, the guiding samples' success), then the table:
#   python3 experiments/ddp/line-search-table.py
set -euo pipefail
cd "$(dirname "$0")/../.."
DDP=${1:-target/release/ddp}
[ -x "$DDP" ] || cargo build --release --bin ddp
out=experiments/results/ddp/line-search
mkdir -p "$out" runs/logs
for ret in paper failure-aware; do
  flags=()
  [ "$ret" = failure-aware ] && flags=(--failure-aware)
  for n in 0 1 2 3 4 5 6 7 8 9; do
    t=train-0$n
    rec="$out/$ret-$t.json"
    [ -s "$rec" ] && continue
    "$DDP" --terrain "$t" --temperature 0.01 --samples 40 --line-search interpolated \
      --candidates "${flags[@]}" > "runs/logs/ddp-line-search-$ret-$t.log" 2>&1
    tail -1 "runs/logs/ddp-line-search-$ret-$t.log" > "$rec.new" && mv "$rec.new" "$rec"
    echo "$ret $t done"
  done
done
python3 experiments/ddp/line-search-table.py
