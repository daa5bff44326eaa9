"""make-queues.py [BASELINE_GRID VARIANT_GRID]: writes runs/queue-0.txt and runs/queue-1.txt,
the cells the two grids (default paper-rerun.toml and future-work.toml) have left, one
queue per worker. They go in (network, seed) trios kept on one worker: the baseline cell,
then its labelled twins, which read the θ⁰ the first of them fitted from the cache. The
two queues are balanced by the seed-0 cells' times, which each line carries
(`GRIDFILE INDEX  # ID ~SECONDSs`) for worker.sh's deadline. Existing queues are kept
unless --force is given."""
import os, re, subprocess, sys
os.chdir(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", ".."))
force = "--force" in sys.argv[1:]
args = [a for a in sys.argv[1:] if a != "--force"]
RR, FW = (args if len(args) == 2 else
          ("experiments/grids/paper-rerun.toml", "experiments/grids/future-work.toml"))
existing = [f"runs/queue-{w}.txt" for w in (0, 1) if os.path.exists(f"runs/queue-{w}.txt")]
if existing and not force:
    sys.exit(f"{', '.join(existing)} exist (a worker may be reading them): --force replaces them")
def cells(f):
    out = subprocess.run(["runs/bin-acc/grid", "list", f], capture_output=True, text=True, check=True).stdout
    for line in out.splitlines():
        m = re.match(r"\s*(\d+)\s+(\S+)\s+(.*)", line)
        if m: yield int(m[1]), m[2], m[3]
fw, rr = list(cells(FW)), list(cells(RR))
secs = {}
for _, cid, st in fw + rr:
    m = re.search(r"(\d+) s", st)
    if st.startswith("done") and m: secs[cid] = int(m[1])
trios = {}
for f, lst in ((RR, rr), (FW, fw)):
    for i, cid, st in lst:
        m = re.match(r"(.+?)(?:-(curriculum|dropout))?-t10-s(\d)$", cid)
        if not m or st.startswith("done"): continue
        net, var, seed = m[1], m[2] or "", int(m[3])
        est = secs.get(f"{net}-{var}-t10-s0".replace("--", "-")) or secs.get(f"{net}-t10-s0", 1500)
        trios.setdefault((seed, net), []).append((f, i, cid, est))
load, queues = [0, 0], [[], []]
for key in sorted(trios):
    w = 0 if load[0] <= load[1] else 1
    for f, i, cid, est in trios[key]:
        queues[w].append(f"{f} {i}  # {cid} ~{est}s"); load[w] += est
for w in (0, 1):
    open(f"runs/queue-{w}.txt", "w").write("\n".join(queues[w]) + "\n")
    print(w, len(queues[w]), f"{load[w]/3600:.1f} h")
