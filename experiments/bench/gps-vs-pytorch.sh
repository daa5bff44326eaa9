#!/usr/bin/env bash
# Φ + gradient at the paper's scale, Burn (`bench gps` as `train` runs it: terrain by
# terrain, 2 chunks each, FTZ/DAZ) against PyTorch's (experiments/bench/torch_phi.py),
# one right after the other for each net, so that the pair shares the machine's state.
# Prints one JSON line per net:
#   {"arch", "activation", "burn_min_s", "torch_min_s", "ratio"}
# Usage: experiments/bench/gps-vs-pytorch.sh [PYTHON] [REPEATS]
# PYTHON: a Python with PyTorch (default the venv experiments/bench/setup-torch.sh makes,
# ~/.cache/gps-biped-torch).
set -eu
cd "$(dirname "$0")/../.."
PY=${1:-${XDG_CACHE_HOME:-$HOME/.cache}/gps-biped-torch/bin/python}
REPEATS=${2:-5}
TORCH=experiments/bench/torch_phi.py
BENCH=target/release/bench
[ -x "$BENCH" ] || cargo build --release --bin bench
[ -x "$PY" ] || { echo "no PyTorch at $PY: run experiments/bench/setup-torch.sh" >&2; exit 2; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for spec in shallow50:softplus shallow100:softplus deep20:softplus deep50:softplus rnn20:softplus rnn50:softplus deep50:relu; do
  arch=${spec%%:*}; act=${spec##*:}
  burn=$("$BENCH" gps --arch "$arch" --activation "$act" --chunks 2 --by-terrain --flush-denormals --repeats "$REPEATS" | tail -1)
  if [ "$act" = softplus ]; then
    "$PY" "$TORCH" --denormals flush --archs "$arch" --reps "$REPEATS" --json "$tmp/t.json" > /dev/null
    torch=$(cat "$tmp/t.json")
  else
    torch='{"results": []}'
  fi
  python3 - "$arch" "$act" "$burn" "$torch" <<'PY'
import json, sys
arch, act, burn, torch = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), json.loads(sys.argv[4])
b = min(burn["all_seconds"])
t = [r["min_s"] for r in torch["results"] if r["arch"] == arch]
t = t[0] if t else None
print(json.dumps({"arch": arch, "activation": act, "burn_min_s": round(b, 3),
                  "torch_min_s": None if t is None else round(t, 3),
                  "ratio": None if t is None else round(b / t, 2)}))
PY
done
