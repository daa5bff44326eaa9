"""The Gymnasium environment stepped from two Python threads against one after the
other: the physics runs with the GIL released, so two threads use both cores.
    python experiments/bench/python-env-threads.py      (after pip install ./python)
Prints JSON: the seconds of each way (3 repeats) and the speed-up of the minima."""
import threading, time, numpy as np, gymnasium, gps_biped, json
def run(env, n):
    env.reset(seed=0)
    a = np.zeros(6)
    for _ in range(n):
        _, _, term, trunc, _ = env.step(a)
        if term or trunc: env.reset()
envs = [gymnasium.make("GpsBiped-v0", terrain="train-00", terminate_on_failure=False) for _ in range(2)]
n = 3000
res = {}
for rep in range(3):
    t = time.perf_counter(); [run(e, n) for e in envs]; seq = time.perf_counter() - t
    t = time.perf_counter(); th = [threading.Thread(target=run, args=(e, n)) for e in envs]; [x.start() for x in th]; [x.join() for x in th]; par = time.perf_counter() - t
    res.setdefault("sequential_s", []).append(round(seq, 3)); res.setdefault("two_threads_s", []).append(round(par, 3))
res["steps"] = 2 * n
res["speedup_min"] = round(min(res["sequential_s"]) / min(res["two_threads_s"]), 2)
print(json.dumps(res))
