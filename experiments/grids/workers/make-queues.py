#!/usr/bin/env python3
"""make-queues.py [BASELINE_GRID VARIANT_GRID]: writes runs/queue-0.txt and runs/queue-1.txt,
the cells the two grids (default paper-rerun.toml and future-work.toml) have left, one
queue per worker. They go in (network, seed) trios kept on one worker: the baseline cell,
then its labelled twins, which read the θ⁰ the first of them fitted from the cache. Each
line carries its cell's estimated seconds (`GRIDFILE INDEX  # ID ~SECONDSs`, for
worker.sh's deadline): the median of the finished cells of the same network and method,
else of the same network. The queues are balanced by them. A cell a worker is training
(runs/current-CORE) is left out, and the rest of its trio goes first on that worker's
queue. Existing queues are kept unless --force is given."""
import fcntl
import os
import re
import statistics
import subprocess
import sys

os.chdir(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", ".."))
force = "--force" in sys.argv[1:]
args = [a for a in sys.argv[1:] if a != "--force"]
BASELINE, VARIANTS = (args if len(args) == 2 else
                      ("experiments/grids/paper-rerun.toml", "experiments/grids/future-work.toml"))
existing = [f"runs/queue-{w}.txt" for w in (0, 1) if os.path.exists(f"runs/queue-{w}.txt")]
if existing and not force:
    sys.exit(f"{', '.join(existing)} exist (a worker may be reading them): --force replaces them")

# The workers' own locks, held until the new queues are in place, so that no worker takes
# a cell from the old ones meanwhile.
os.makedirs("runs", exist_ok=True)
locks = [open(f"runs/queue-{w}.txt.lock", "w") for w in (0, 1)]
for lock in locks:
    fcntl.flock(lock, fcntl.LOCK_EX)

# A cell id: its network, its label (a variant of the network; none for the baseline), its
# terrains and its seed.
CELL = re.compile(r"(.+?)(?:-(curriculum|dropout|failure-aware|mdgps-paper-return|mdgps))?-t(\d+)-s(\d+)$")


def cells(grid):
    """(index, id, status) of every cell, as `grid list` prints them."""
    out = subprocess.run(["runs/bin-acc/grid", "list", grid],
                         capture_output=True, text=True, check=True).stdout
    for line in out.splitlines():
        m = re.match(r"\s*(\d+)\s+(\S+)\s+(.*)", line)
        if m:
            yield int(m[1]), m[2], m[3]


training = {}
for w in (0, 1):
    if os.path.exists(f"runs/current-{w}"):
        fields = open(f"runs/current-{w}").read().split()
        if len(fields) >= 2:
            training[(fields[0], int(fields[1]))] = w

listed = {grid: list(cells(grid)) for grid in (BASELINE, VARIANTS)}
by_method, by_network = {}, {}
for grid, lst in listed.items():
    for _, cid, status in lst:
        m, secs = CELL.match(cid), re.search(r"(\d+) s", status)
        if m and status.startswith("done") and secs:
            by_method.setdefault((m[1], m[2] or ""), []).append(int(secs[1]))
            by_network.setdefault(m[1], []).append(int(secs[1]))


def estimate(net, method):
    times = by_method.get((net, method)) or by_network.get(net) or [1500]
    return round(statistics.median(times))


trios, owner = {}, {}
for grid, lst in listed.items():
    for i, cid, status in lst:
        m = CELL.match(cid)
        if not m or status.startswith("done"):
            continue
        key = (int(m[4]), m[1], m[3])
        if (grid, i) in training:
            # The rest of its trio goes to the same worker, which then finds its θ⁰.
            owner[key] = training[(grid, i)]
            continue
        trios.setdefault(key, []).append((grid, i, cid, estimate(m[1], m[2] or "")))

load, queues = [0, 0], [[], []]
for key in sorted(trios, key=lambda k: (k not in owner, k)):
    w = owner.get(key, 0 if load[0] <= load[1] else 1)
    for grid, i, cid, est in trios[key]:
        queues[w].append(f"{grid} {i}  # {cid} ~{est}s")
        load[w] += est
for w in (0, 1):
    with open(f"runs/queue-{w}.txt.new", "w") as f:
        f.write("\n".join(queues[w]) + "\n")
    os.replace(f"runs/queue-{w}.txt.new", f"runs/queue-{w}.txt")
    print(f"worker {w}: {len(queues[w])} cells, about {load[w] / 3600:.1f} hours")
