#!/usr/bin/env bash
# next.sh: starts a worker on each core, as at the start of a sitting: a cell that was
# training when the last one ended (runs/current-CORE) goes back on top of its queue and
# resumes from its run state. Set runs/deadline first (date -d 'HH:MM UTC' +%s > runs/deadline).
cd "$(dirname "$0")/../../.."
for c in 0 1; do
  if [[ -s runs/current-$c ]]; then
    { cat runs/current-$c; cat runs/queue-$c.txt; } > runs/queue-$c.txt.new && mv runs/queue-$c.txt.new runs/queue-$c.txt
    rm -f runs/current-$c
  fi
  nohup experiments/grids/workers/worker.sh $c > /dev/null 2>&1 &
done
