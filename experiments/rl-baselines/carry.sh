#!/usr/bin/env bash
# Carries an unfinished PPO run from one machine to the next, through git: a run's
# checkpoint is small (model.zip with its optimizer state, about 70 KB, the observation
# normalization, progress.json and the curve), while TQC's replay buffer (0.5 GB) is not,
# so a TQC run cannot be carried and has to finish where it started.
#   carry.sh save runs/rl/ppo-10M-s0    # → experiments/results/rl-baselines/unfinished/ppo-10M-s0/, to commit
#   carry.sh restore ppo-10M-s0         # → runs/rl/ppo-10M-s0/, then the same train command resumes it
# restore refuses to replace a local run that is as far along or further.
set -euo pipefail
cd "$(dirname "$0")/../.."
STORE=experiments/results/rl-baselines/unfinished
FILES=(model.zip vecnormalize.pkl progress.json curve.jsonl)
steps() { python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["steps"])' "$1"; }
case "${1:-}" in
save)
    run=${2:?usage: carry.sh save RUN_DIR}
    [ -f "$run/progress.json" ] || { echo "carry.sh: $run holds no run (no progress.json)" >&2; exit 1; }
    algo=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["algo"])' "$run/progress.json")
    [ "$algo" != tqc ] || { echo "carry.sh: $run is a TQC run; its replay buffer cannot be carried" >&2; exit 1; }
    [ ! -f "$run/result.json" ] || { echo "carry.sh: $run is finished; record it with python -m gps_biped.compare --add $run" >&2; exit 1; }
    dest=$STORE/$(basename "$run")
    mkdir -p "$STORE"
    tmp=$(mktemp -d "$STORE/.carry.XXXXXX")
    for f in "${FILES[@]}"; do [ ! -f "$run/$f" ] || cp "$run/$f" "$tmp/"; done
    rm -rf "$dest.old"; [ ! -d "$dest" ] || mv "$dest" "$dest.old"
    mv "$tmp" "$dest" && rm -rf "$dest.old"
    echo "carried $run at $(steps "$dest/progress.json") steps to $dest"
    ;;
restore)
    name=${2:?usage: carry.sh restore NAME}
    src=$STORE/$name
    [ -f "$src/progress.json" ] || { echo "carry.sh: nothing carried under $src" >&2; exit 1; }
    dest=runs/rl/$name
    if [ -f "$dest/progress.json" ] && [ "$(steps "$dest/progress.json")" -ge "$(steps "$src/progress.json")" ]; then
        echo "carry.sh: $dest is already at $(steps "$dest/progress.json") steps; left as it is" >&2; exit 1
    fi
    mkdir -p "$dest"
    for f in "${FILES[@]}"; do [ ! -f "$src/$f" ] || cp "$src/$f" "$dest/"; done
    echo "restored $dest at $(steps "$dest/progress.json") steps"
    ;;
*)
    echo "usage: carry.sh save RUN_DIR | carry.sh restore NAME" >&2; exit 2 ;;
esac
