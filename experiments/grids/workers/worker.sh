#!/usr/bin/env bash
# worker.sh CORE: trains the cells of runs/queue-CORE.txt (make-queues.py),
# one at a time, pinned to core CORE, and commits each finished cell's record
# (commit-cell.sh). The queue is re-read before each cell, so it can be edited while the
# worker runs. With runs/deadline (a Unix time: when the sitting ends) it takes the first
# cell whose estimate ends before then, else the first.
# runs/current-CORE names the cell in training (next.sh puts it back on the queue);
# runs/stop-CORE stops the worker after its cell. A line may name the frozen build that
# trains it (`bin=runs/bin-NAME`, setup.sh NAME); else runs/bin-acc.
set -u
cd "$(dirname "$0")/../../.."
core=$1
q=runs/queue-$core.txt
log=runs/logs/q$core.log
while [[ ! -e runs/stop-$core ]]; do
  line=$(exec 8>"$q.lock"; flock 8
    left=$(( $(cat runs/deadline 2>/dev/null || echo 0) - $(date +%s) ))
    pick=$(awk -v left="$left" 'NF && $1 !~ /^#/ {
        est = 0; if (match($0, /~[0-9]+s/)) est = substr($0, RSTART + 1, RLENGTH - 2) + 0
        if (left <= 0 || est <= left) { print NR; exit } }' "$q")
    [[ -z "$pick" ]] && pick=$(awk 'NF && $1 !~ /^#/ { print NR; exit }' "$q")
    [[ -z "$pick" ]] && exit 0
    sed -n "${pick}p" "$q"
    sed -i "${pick}d" "$q")
  [[ -z "$line" ]] && break
  read -r file idx _ <<< "$line"
  bin=$(grep -oE 'bin=[^ ]+' <<< "$line" | head -1 | cut -d= -f2)
  bin=${bin:-runs/bin-acc}
  name=$(basename "$file" .toml)
  echo "$(date -u +%FT%TZ) start $line" >> "$log"
  echo "$line" > runs/current-$core
  taskset -c "$core" "$bin/grid" run "$file" --task-index "$idx" >> "runs/logs/$name-$idx.log" 2>&1
  rc=$?
  echo "$(date -u +%FT%TZ) end $file $idx rc=$rc" >> "$log"
  rm -f runs/current-$core
  if [[ $rc -eq 0 ]]; then BIN=$bin experiments/grids/workers/commit-cell.sh "$file" "$idx" >> "$log" 2>&1; else echo "$line" >> runs/failed.txt; fi
done
