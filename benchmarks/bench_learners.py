"""Speed of the learners: one MLPQ learning step, and training with the World in the loop.

Measures, on this machine:

1. One learning step of Algorithm 2 (7-256-4 network, minibatch 100, full 50,000-transition
   buffer, Adam, Huber loss, double DQN target, gradient clipping, hard target update),
   three ways: qavoid's ``MLPQ.learn``; a straightforward numpy version of the same step
   (written below, the way one would write it first); and PyTorch, only if it is installed
   (it is never a dependency of qavoid). Targets: ours <= straightforward numpy, and at least
   3x faster than PyTorch.
2. 100,000 training iterations of the 7-sensor MLPQ through ``train`` on a BatchWorld (a World
   with ``--n-cars 1``; World steps, acting and bookkeeping included) against 100,000 bare
   learning steps.
   Target: ratio <= 1.5.

3. Side by side (``--before FOLDER``): the learning step of 1 for the ``qavoid`` in FOLDER (e.g. a
   checkout made with ``git worktree add /tmp/before <commit>``) and for this repository, each
   in fresh processes, in alternating order, for ``--rounds`` rounds; and the step's 9 matrix
   products alone (its floor: the forward passes on s, s' through the online and the target
   network, and backward's dW2, dA1, dW1), timed the same way. Prints the best and the median
   of the rounds, the ratio before / after and the ratio of each to the floor. By default the
   children run with ``OPENBLAS_NUM_THREADS=1`` (the step's own cost); ``--blas-threads-free``
   leaves the variable unset, as a user's script does, and ``--batch 400`` sets the minibatch.
4. ``--blas``: the learning step at ``--batch`` in this process, with the BLAS's own thread
   count (run it without ``OPENBLAS_NUM_THREADS``), limited to one thread as ``MLPQ.learn`` runs
   and with the limit switched off, turn about.
5. ``--subnormal``: the learning step with the optimiser's subnormal moments as learning left
   them (its flush, ``qavoid.optim.FLUSH_EVERY``, switched off) and flushed, turn about: for an
   agent trained on a World, and for one that kept learning from one repeated transition.

Run: ``python benchmarks/bench_learners.py`` (``--quick`` for a short run with fewer steps),
``python benchmarks/bench_learners.py --before /tmp/before [--rounds 7] [--batch 400]``,
``env -u OPENBLAS_NUM_THREADS python benchmarks/bench_learners.py --blas --batch 400``,
``python benchmarks/bench_learners.py --subnormal``.
"""
import argparse
import contextlib
import json
import os
import platform
import statistics
import subprocess
import sys
import time

import numpy as np

OBS_DIM, HIDDEN, N_ACTIONS, BATCH, BUFFER = 7, 256, 4, 100, 50_000
GAMMA, LR, CLIP, TARGET_EVERY, DELTA = 0.95, 1e-3, 10.0, 500, 1.0


def machine():
    cpu = platform.processor() or "unknown CPU"
    # Linux names the CPU in /proc/cpuinfo; elsewhere keep platform's (often empty) answer
    with contextlib.suppress(OSError, StopIteration), open("/proc/cpuinfo") as f:
        cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    return (f"{cpu}, {os.cpu_count()} logical CPUs, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, numpy {np.__version__}")


def random_buffer(rng):
    """Replay contents: (obs, action, reward, next_obs, terminated) arrays of BUFFER rows."""
    return (rng.random((BUFFER, OBS_DIM), dtype=np.float32), rng.integers(0, N_ACTIONS, BUFFER),
            rng.choice(np.array([0.05, -5.0], np.float32), BUFFER, p=[0.97, 0.03]),
            rng.random((BUFFER, OBS_DIM), dtype=np.float32), (rng.random(BUFFER) < 0.03).astype(np.float32))


def time_per_call(fn, n, warmup=200, repeats=3):
    """Seconds per call: the best of ``repeats`` runs of ``n`` calls, (wall clock, CPU time).

    Shared machines make wall-clock times noisy; CPU time (of all this process's threads)
    is steadier for single-threaded code. Both are printed.
    """
    for _ in range(warmup):
        fn()
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(n):
            fn()
        best_wall = min(best_wall, (time.perf_counter() - wall) / n)
        best_cpu = min(best_cpu, (time.process_time() - cpu) / n)
    return best_wall, best_cpu


def timed(fn):
    """Run fn() once; return (wall seconds, CPU seconds)."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


HERE = os.path.dirname(os.path.abspath(__file__))


# ---- 1a. qavoid --------------------------------------------------------------------------
def qavoid_step(data, batch=BATCH):
    from qavoid.mlpq import MLPQ
    agent = MLPQ(OBS_DIM, N_ACTIONS, hidden=(HIDDEN,), batch_size=batch, buffer_size=BUFFER, lr=LR, gamma=GAMMA,
                 loss="huber", optimiser="adam", double_dqn=True, grad_clip=CLIP, target_update="hard",
                 target_update_every=TARGET_EVERY, reward_scale=1.0, seed=0)
    agent.replay.add_batch(*data)
    return agent.learn


# ---- 1b. the straightforward numpy version of the same step ---------------------------------
def numpy_step(data):
    obs_buf, act_buf, rew_buf, next_buf, term_buf = data
    rng = np.random.default_rng(0)
    W1 = (rng.standard_normal((OBS_DIM, HIDDEN)) * np.sqrt(2 / OBS_DIM)).astype(np.float32)
    b1 = np.zeros(HIDDEN, np.float32)
    W2 = (rng.standard_normal((HIDDEN, N_ACTIONS)) * np.sqrt(2 / HIDDEN)).astype(np.float32)
    b2 = np.zeros(N_ACTIONS, np.float32)
    params = [W1, b1, W2, b2]
    target = [p.copy() for p in params]
    m = [np.zeros_like(p) for p in params]
    v = [np.zeros_like(p) for p in params]
    state = {"t": 0}

    def q_net(p, x):
        return np.maximum(0, x @ p[0] + p[1]) @ p[2] + p[3]

    def step():
        idx = rng.integers(0, BUFFER, BATCH)
        s, a, r, s2, d = obs_buf[idx], act_buf[idx], rew_buf[idx], next_buf[idx], term_buf[idx]
        a2 = np.argmax(q_net(params, s2), axis=1)
        y = r + GAMMA * (1 - d) * q_net(target, s2)[np.arange(BATCH), a2]
        h_pre = s @ W1 + b1
        h = np.maximum(0, h_pre)
        q = h @ W2 + b2
        e = q[np.arange(BATCH), a] - y
        loss = np.mean(np.where(np.abs(e) <= DELTA, 0.5 * e ** 2, DELTA * (np.abs(e) - 0.5 * DELTA)))
        dq = np.zeros_like(q)
        dq[np.arange(BATCH), a] = np.clip(e, -DELTA, DELTA) / BATCH
        dW2 = h.T @ dq
        db2 = dq.sum(0)
        dh = (dq @ W2.T) * (h_pre > 0)
        dW1 = s.T @ dh
        db1 = dh.sum(0)
        grads = [dW1, db1, dW2, db2]
        norm = np.sqrt(sum((g ** 2).sum() for g in grads))
        if norm > CLIP:
            grads = [g * (CLIP / norm) for g in grads]
        state["t"] += 1
        t = state["t"]
        for i, (p, g) in enumerate(zip(params, grads)):
            m[i] = 0.9 * m[i] + 0.1 * g
            v[i] = 0.999 * v[i] + 0.001 * g ** 2
            m_hat = m[i] / (1 - 0.9 ** t)
            v_hat = v[i] / (1 - 0.999 ** t)
            p -= LR * m_hat / (np.sqrt(v_hat) + 1e-8)
        if t % TARGET_EVERY == 0:
            for tp, p in zip(target, params):
                tp[...] = p
        return float(loss)

    return step


# ---- 1c. PyTorch (only if installed) -----------------------------------------------------
def torch_step(data):
    import torch
    torch.manual_seed(0)
    obs_buf, act_buf, rew_buf, next_buf, term_buf = (torch.as_tensor(x) for x in data)
    net = torch.nn.Sequential(torch.nn.Linear(OBS_DIM, HIDDEN), torch.nn.ReLU(), torch.nn.Linear(HIDDEN, N_ACTIONS))
    target = torch.nn.Sequential(torch.nn.Linear(OBS_DIM, HIDDEN), torch.nn.ReLU(),
                                 torch.nn.Linear(HIDDEN, N_ACTIONS))
    target.load_state_dict(net.state_dict())
    opt = torch.optim.Adam(net.parameters(), lr=LR)
    state = {"t": 0}

    def step():
        idx = torch.randint(0, BUFFER, (BATCH,))
        s, a, r, s2, d = obs_buf[idx], act_buf[idx], rew_buf[idx], next_buf[idx], term_buf[idx]
        with torch.no_grad():
            a2 = net(s2).argmax(dim=1, keepdim=True)
            y = r + GAMMA * (1 - d) * target(s2).gather(1, a2).squeeze(1)
        q = net(s).gather(1, a[:, None]).squeeze(1)
        loss = torch.nn.functional.smooth_l1_loss(q, y, beta=DELTA)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), CLIP)
        opt.step()
        state["t"] += 1
        if state["t"] % TARGET_EVERY == 0:
            target.load_state_dict(net.state_dict())
        return loss.item()

    return step, torch


# ---- 1d. the floor: the step's 9 matrix products alone -------------------------------------
def matmul_floor(batch=BATCH):
    """The 9 products of one learning step, on preallocated arrays of the step's shapes."""
    rng = np.random.default_rng(0)
    x, x_next = (rng.random((batch, OBS_DIM), dtype=np.float32) for _ in range(2))
    w1, w1_target = (rng.random((OBS_DIM, HIDDEN), dtype=np.float32) for _ in range(2))
    w2, w2_target = (rng.random((HIDDEN, N_ACTIONS), dtype=np.float32) for _ in range(2))
    h, h_next, h_target = (np.empty((batch, HIDDEN), np.float32) for _ in range(3))
    q, q_next, q_target = (np.empty((batch, N_ACTIONS), np.float32) for _ in range(3))
    dq = rng.random((batch, N_ACTIONS), dtype=np.float32)
    dw1, dw2, dh = np.empty_like(w1), np.empty_like(w2), np.empty((batch, HIDDEN), np.float32)

    def products():
        np.dot(x_next, w1_target, out=h_target)      # Q_target(s')
        np.dot(h_target, w2_target, out=q_target)
        np.dot(x_next, w1, out=h_next)               # Q_online(s'), double DQN's argmax
        np.dot(h_next, w2, out=q_next)
        np.dot(x, w1, out=h)                         # Q_online(s)
        np.dot(h, w2, out=q)
        np.dot(h.T, dq, out=dw2)                     # backward
        np.dot(dq, w2.T, out=dh)
        np.dot(x.T, dh, out=dw1)
    return products


def measure_step(batch, n_steps, repeats):
    """Seconds per call of the learning step and of its floor, one entry per repeat (child process)."""
    import qavoid
    data = random_buffer(np.random.default_rng(0))
    out = {"qavoid": qavoid.__file__}
    for name, fn in (("step", qavoid_step(data, batch)), ("floor", matmul_floor(batch))):
        for _ in range(200):
            fn()
        walls, cpus = [], []
        for _ in range(repeats):
            wall, cpu = time.perf_counter(), time.process_time()
            for _ in range(n_steps):
                fn()
            walls.append((time.perf_counter() - wall) / n_steps)
            cpus.append((time.process_time() - cpu) / n_steps)
        out[name] = {"wall": walls, "cpu": cpus}
    return out


def _child(folder, batch, n_steps, repeats, blas_free):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.path.abspath(folder), HERE]))
    if blas_free:
        env.pop("OPENBLAS_NUM_THREADS", None)
    else:
        env["OPENBLAS_NUM_THREADS"] = "1"
    code = (f"import json, sys; sys.path[:0] = [{os.path.abspath(folder)!r}, {HERE!r}]; "
            f"import bench_learners; "
            f"print(json.dumps(bench_learners.measure_step({batch}, {n_steps}, {repeats})))")
    done = subprocess.run([sys.executable, "-c", code], env=env, cwd=HERE, check=True, capture_output=True,
                          text=True)
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got["qavoid"].startswith(os.path.abspath(folder)), got["qavoid"]
    return got


def side_by_side(before, after, rounds, batch, n_steps, repeats, blas_free):
    """Part 3: before and after in fresh processes, turn about; prints best and median of the rounds."""
    times = {side: {"step": {"wall": [], "cpu": []}, "floor": {"wall": [], "cpu": []}} for side in ("before", "after")}
    folders = {"before": before, "after": after}
    for r in range(rounds):
        for side in (("before", "after") if r % 2 == 0 else ("after", "before")):
            got = _child(folders[side], batch, n_steps, repeats, blas_free)
            for what in ("step", "floor"):
                for clock in ("wall", "cpu"):
                    times[side][what][clock] += got[what][clock]
        print(f"round {r + 1}/{rounds} done", file=sys.stderr, flush=True)
    threads = "unset" if blas_free else "1"
    print(f"\n3. one learning step side by side: {OBS_DIM}-{HIDDEN}-{N_ACTIONS}, batch {batch}, buffer "
          f"{BUFFER:,}, Adam, Huber, double DQN, hard target, clip {CLIP:g}; OPENBLAS_NUM_THREADS {threads}")
    print(f"   {rounds} rounds turn about x {repeats} repeats of {n_steps:,} steps; microseconds per step, "
          f"best / median")
    print(f"   before: {os.path.abspath(before)}\n   after:  {os.path.abspath(after)}")
    summary = {}
    for clock in ("cpu", "wall"):
        print(f"   {clock} time:")
        for side in ("before", "after"):
            step, floor = times[side]["step"][clock], times[side]["floor"][clock]
            best, median = min(step), statistics.median(step)
            fbest, fmedian = min(floor), statistics.median(floor)
            summary[side, clock] = (best, median)
            print(f"     {side:6s} step {best * 1e6:8.1f} / {median * 1e6:8.1f}    9 products {fbest * 1e6:6.1f} / "
                  f"{fmedian * 1e6:6.1f}    step / products {best / fbest:5.2f} / {median / fmedian:5.2f}")
        (b_best, b_med), (a_best, a_med) = summary["before", clock], summary["after", clock]
        print(f"     speed-up before / after: {b_best / a_best:.2f}x best, {b_med / a_med:.2f}x median")


# ---- 4. the library's one-BLAS-thread limit ---------------------------------------------------
def blas_limit_effect(batch, n_steps, rounds):
    """Part 4: the learning step at ``batch`` with the BLAS's own thread count, limited to one
    thread (as MLPQ.learn runs) and not limited (qavoid.blas_threads switched off), turn about."""
    import qavoid.blas_threads as blas_threads
    libraries = blas_threads.blas_libraries()
    if not libraries:
        print("\n4. threadpoolctl is not installed: the library cannot limit the BLAS threads")
        return
    counts = [lib.get_num_threads() for lib in libraries]
    learn = qavoid_step(random_buffer(np.random.default_rng(0)), batch)
    times = {"limited": [], "not limited": []}
    for r in range(rounds):
        for name in (("limited", "not limited") if r % 2 == 0 else ("not limited", "limited")):
            blas_threads._BLAS = libraries if name == "limited" else []
            times[name].append(time_per_call(learn, n_steps, warmup=20, repeats=1))
    blas_threads._BLAS = libraries
    print(f"\n4. one learning step at batch {batch} with the BLAS's own thread count {counts} "
          f"(OPENBLAS_NUM_THREADS {os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}): limited to one thread "
          f"as MLPQ.learn runs, and not limited; {rounds} rounds of {n_steps} steps, best / median, ms")
    for name, got in times.items():
        walls, cpus = [w for w, _ in got], [c for _, c in got]
        print(f"   {name:12s} wall {min(walls) * 1e3:7.2f} / {statistics.median(walls) * 1e3:7.2f}   "
              f"CPU {min(cpus) * 1e3:7.2f} / {statistics.median(cpus) * 1e3:7.2f}")
    slow, fast = times["not limited"], times["limited"]
    print(f"   not limited / limited, wall: {min(w for w, _ in slow) / min(w for w, _ in fast):.1f}x best, "
          f"{statistics.median(w for w, _ in slow) / statistics.median(w for w, _ in fast):.1f}x median")


def subnormal_effect(iterations, n_steps, rounds):
    """Part 5: the learning step with the optimiser's moments as learning left them with the
    flush switched off, and flushed (the library's rule), turn about, for two agents: one
    trained on a World, and one that kept learning from a buffer of one repeated transition
    (whose ReLU units die: the case the flush is for)."""
    from qavoid import optim
    from qavoid.mlpq import MLPQ, MLPQConfig
    from qavoid.training import train
    from qavoid.world import World
    every, never = optim.FLUSH_EVERY, 10 ** 12
    world = World(layout="train", sensors=7, seed=0)
    trained = MLPQ.for_world(world, config=MLPQConfig(), learning_starts=0, seed=0)
    stuck = MLPQ.for_world(world, config=MLPQConfig(), seed=0)
    obs, _ = world.reset_batch(seed=0)
    one = (obs, np.zeros(1, np.int64), np.full(1, 0.05, np.float32), obs, np.zeros(1, np.float32))
    for _ in range(1000):
        stuck.replay.add_batch(*one)
    optim.FLUSH_EVERY = never                          # learn as without the flush
    train(trained, world, iterations, seed=0, progress=False, log_every=iterations)
    for _ in range(iterations):
        stuck.learn()
    tiny = np.finfo(np.float32).tiny
    print(f"\n5. the learning step with subnormal optimiser moments and flushed; {rounds} rounds of {n_steps} "
          f"steps from the moments learning left, microseconds per step (CPU, best / median)")
    for what, agent in ((f"after {iterations:,} iterations of train on a World", trained),
                        (f"after {iterations:,} learning steps on one repeated transition", stuck)):
        state = agent.optimiser.state
        n = sum(int(np.count_nonzero((a != 0) & (np.abs(a) < tiny))) for v in state.values() for a in v)
        print(f"   {what}: {n:,} of {sum(a.size for v in state.values() for a in v):,} moments subnormal")
        left = {k: [a.copy() for a in v] for k, v in state.items()}
        times = {"not flushed": [], "flushed": []}
        for r in range(rounds):
            for name in (("not flushed", "flushed") if r % 2 == 0 else ("flushed", "not flushed")):
                for k, arrays in state.items():        # the moments as learning left them
                    for a, b in zip(arrays, left[k]):
                        np.copyto(a, b)
                optim.FLUSH_EVERY = every if name == "flushed" else never
                times[name].append(time_per_call(agent.learn, n_steps, warmup=0, repeats=1)[1])
        for name, got in times.items():
            print(f"      {name:12s} {min(got) * 1e6:7.1f} / {statistics.median(got) * 1e6:7.1f}")
    optim.FLUSH_EVERY = every


# ---- 2. training with the World in the loop -------------------------------------------------
def training_ratio(iterations, n_cars):
    """(wall, CPU) seconds of train() for ``iterations``, and of as many bare learning steps."""
    from qavoid.mlpq import MLPQ, MLPQConfig
    from qavoid.training import train
    from qavoid.world import BatchWorld, World
    world = (World(layout="train", sensors=7, seed=0) if n_cars == 1 else   # one car: a World
             BatchWorld(layout="train", sensors=7, n_cars=n_cars, seed=0))
    # MLPQConfig's defaults, the step of part 1 (not MLPQ.for_world's driver recipe, whose
    # mirrored minibatches cost more); learning_starts=0: every iteration is a learning step,
    # as in the bare loop below
    agent = MLPQ.for_world(world, config=MLPQConfig(), learning_starts=0, seed=0)
    t_train = timed(lambda: train(agent, world, iterations, seed=0, progress=False, log_every=10_000))
    bare = MLPQ.for_world(world, config=MLPQConfig(), seed=0)
    bare.replay.add_batch(*random_buffer(np.random.default_rng(1)))

    def learn_steps():
        for _ in range(iterations):
            bare.learn()
    t_bare = timed(learn_steps)
    return t_train, t_bare, agent.updates


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps (a rough measurement in seconds)")
    parser.add_argument("--n-cars", type=int, default=16, help="cars in the BatchWorld of part 2")
    parser.add_argument("--before", help="part 3 only: folder holding the qavoid to compare the step against")
    parser.add_argument("--rounds", type=int, default=6, help="part 3: rounds, turn about")
    parser.add_argument("--batch", type=int, default=BATCH, help="part 3: minibatch size")
    parser.add_argument("--blas-threads-free", action="store_true",
                        help="part 3: leave OPENBLAS_NUM_THREADS unset in the children")
    parser.add_argument("--blas", action="store_true",
                        help="part 4 only: the learning step at --batch with and without the one-thread limit")
    parser.add_argument("--subnormal", action="store_true",
                        help="part 5 only: a trained agent's learning step with subnormal moments and flushed")
    args = parser.parse_args()
    if args.subnormal:
        print(f"machine: {machine()}")
        subnormal_effect(5_000 if args.quick else 20_000, 500 if args.quick else 2000, 6)
        return
    if args.blas:
        print(f"machine: {machine()}")
        blas_limit_effect(args.batch, 50 if args.quick else 300, 6)
        return
    if args.before:
        print(f"machine: {machine()}")
        side_by_side(args.before, os.path.dirname(HERE), args.rounds, args.batch, 300 if args.quick else 2000,
                     3, args.blas_threads_free)
        return
    n_steps = 500 if args.quick else 5000
    iterations = 10_000 if args.quick else 100_000
    print(f"machine: {machine()}")
    data = random_buffer(np.random.default_rng(0))

    print(f"\n1. one learning step: {OBS_DIM}-{HIDDEN}-{N_ACTIONS}, batch {BATCH}, buffer {BUFFER:,}, Adam, "
          f"Huber, double DQN, clip {CLIP:g} (mean of {n_steps:,} steps)")
    t_ours = time_per_call(qavoid_step(data), n_steps)
    t_numpy = time_per_call(numpy_step(data), n_steps)
    print("   (microseconds per step: wall clock / CPU time)")
    print(f"   qavoid MLPQ.learn      {t_ours[0] * 1e6:8.1f} / {t_ours[1] * 1e6:8.1f}")
    print(f"   straightforward numpy  {t_numpy[0] * 1e6:8.1f} / {t_numpy[1] * 1e6:8.1f}   "
          f"ours / numpy = {t_ours[0] / t_numpy[0]:.2f} wall, {t_ours[1] / t_numpy[1]:.2f} CPU (target <= 1)")
    try:
        step, torch = torch_step(data)
    except ImportError:
        print("   PyTorch                not installed: skipped (pip install torch to compare)")
    else:
        for threads in sorted({torch.get_num_threads(), 1}, reverse=True):
            torch.set_num_threads(threads)
            t_torch = time_per_call(step, n_steps // 5, warmup=50)  # fewer: it can be slow
            print(f"   PyTorch {torch.__version__}, {threads} thread(s) {t_torch[0] * 1e6:8.1f} / "
                  f"{t_torch[1] * 1e6:8.1f}   torch / ours = {t_torch[0] / t_ours[0]:.2f} wall, "
                  f"{t_torch[1] / t_ours[1]:.2f} CPU (target >= 3)")

    print(f"\n2. {iterations:,} iterations of 7-sensor MLPQ: train() on a BatchWorld of {args.n_cars} cars "
          f"vs bare learning steps (seconds: wall clock / CPU time)")
    t_train, t_bare, updates = training_ratio(iterations, args.n_cars)
    print(f"   train (World steps, acting, {updates:,} learning steps)  {t_train[0]:7.2f} / {t_train[1]:7.2f} "
          f"({iterations / t_train[0]:,.0f} it/s)")
    print(f"   {iterations:,} bare learning steps                   {t_bare[0]:7.2f} / {t_bare[1]:7.2f}")
    print(f"   ratio train / bare = {t_train[0] / t_bare[0]:.2f} wall, {t_train[1] / t_bare[1]:.2f} CPU "
          f"(target <= 1.5)")


if __name__ == "__main__":
    main()
