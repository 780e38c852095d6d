"""The grid on a Dask cluster: the same numbers as local processes, the cache, dying workers, Ctrl-C.

Everything runs on 127.0.0.1 only, on a tiny grid with the drive study (3 sensors, 1 seed: a
Q-table and an MLP under the paper's reward, the same two under reward "progress", each with a
driving curve, and the three baseline policies, which are evaluated and have no model file), and
every process a test starts is ended by it.
"""
import json
import os
import pathlib
import re
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from qavoid import cluster
from qavoid import reproduce as rp

distributed = pytest.importorskip(
    "distributed", reason="dask.distributed is not installed: pip install -e '.[dev]' (or '.[cluster]')")

# 1,100 iterations: the MLPs take 100 learning steps (they start at 1,000), enough for a loss curve
TINY = dict(iterations=1_100, seeds=1, sensors=(3,), batch_sizes=(100,), buffer_sizes=(50_000,),
            eval_steps=150, gif_steps=10, drive_study=True, curve_points=2)
CONFIG = rp.ReproduceConfig(**TINY)
N_RUNS = 7  # by hand: qtable + mlpq, both again under "progress", reflex, lane-keeper, rocking
DOCS = pathlib.Path(__file__).resolve().parent.parent / "docs" / "05-reproducing-the-paper.md"
TIMEOUT_S = 240  # a bound on every wait below, for a busy 2-core machine; a healthy run takes seconds


def numbers(data):
    """``data`` without wall-clock and CPU times (keys ``*_s``, ``*_s_mean``, ...) and where it ran."""
    if isinstance(data, dict):
        return {k: numbers(v) for k, v in data.items() if not re.search(r"_s(_|$)", k) and k not in ("scheduler", "jobs")}
    if isinstance(data, list):
        return [numbers(v) for v in data]
    return data


def quiet(line):
    pass


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """The tiny grid trained by the local worker processes (the reference): its output directory."""
    out = tmp_path_factory.mktemp("local")
    rp.reproduce(CONFIG, str(out), jobs=2, log=quiet)
    return out


@pytest.fixture(scope="module")
def local_results(local_run):
    """results.json of the reference run."""
    return json.loads((local_run / "results.json").read_text())


def start_cluster():
    """Someone's scheduler with two single-threaded worker processes, dask's defaults otherwise.

    (qavoid sets its worker-saturation to 1.0 for the sweep: then a worker holds only the run
    it executes, so killing it touches that run alone.) The workers' profiler is off, as
    chapter 05 advises for qavoid's workers: it samples their stacks every 10 ms, which made
    the runs take 1.3-1.6x the CPU time, and it is a worker setting, not the scheduler's.
    """
    import dask

    # the scheduler serves HTTP even without a dashboard: on a free port, as two of these
    # clusters may be up at once (8787 would be taken)
    with dask.config.set({"distributed.worker.profile.enabled": False}):
        local = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                         dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
    return local, distributed.Client(local)


def close_cluster(local, client):
    client.close()
    local.close()


@pytest.fixture(scope="module")
def shared_cluster():
    """A scheduler with workers for the tests that kill none: started once for the module."""
    local, client = start_cluster()
    yield local, client
    close_cluster(local, client)


@pytest.fixture
def dying_cluster():
    """A scheduler of the test's own, whose workers it kills: each killed worker's nanny starts
    another worker process (with its pipe and watcher threads), so the cluster ends with the test."""
    local, client = start_cluster()
    yield local, client
    close_cluster(local, client)


def kill_worker_running(client, key, times, stop):
    """SIGKILL the worker process running task ``key``, ``times`` times (each a different worker).

    A worker is killed only while ``key`` is the one task it holds, so that no other run is
    hit (a worker's death counts against every task it holds). Returns the addresses killed.
    Stops early when ``stop`` is set or after TIMEOUT_S.
    """
    def pid_if_running_only(key, dask_worker=None):  # nested, so that it travels to the worker by value
        tasks = dask_worker.state.tasks
        alone = set(map(str, tasks)) == {key} and tasks[key].state == "executing"
        return os.getpid() if alone else None

    killed, deadline = [], time.monotonic() + TIMEOUT_S
    while len(killed) < times and not stop.is_set() and time.monotonic() < deadline:
        for address, keys in client.processing().items():
            if key in keys and address not in killed:
                try:
                    pid = client.run(pid_if_running_only, key, workers=[address])[address]
                except Exception:  # noqa: BLE001 (the worker went away meanwhile: look again)
                    continue
                if pid is not None:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(address)
        time.sleep(0.02)
    return killed


def mlp_key():
    """The dask key and spec of the MLP run under the paper's reward, when the cache is empty."""
    (spec,) = [s for s in CONFIG.runs() if s.agent == "mlpq" and s.reward == "paper"]
    submitted = sorted(CONFIG.runs(), key=lambda s: -s.cost())  # run_grid's order: slowest first
    return cluster.dask_key(submitted.index(spec), spec), spec


def cache(runs_dir):
    """The cache's content by file name: a record's numbers, a model's arrays (as lists)."""
    import numpy as np

    content = {}
    for path in sorted(pathlib.Path(runs_dir).iterdir()):
        if path.suffix == ".json":
            content[path.name] = numbers(json.loads(path.read_text()))
        else:  # the .npz bytes hold the zip members' write times: compare what they hold
            with np.load(path, allow_pickle=False) as archive:
                content[path.name] = {name: archive[name].tolist() for name in archive.files}
    return content


# ---- the flag -------------------------------------------------------------------------------

def test_parse_scheduler_reads_addresses_and_local_n():
    assert cluster.parse_scheduler("local:3") == ("local", 3)
    assert cluster.parse_scheduler("tcp://10.0.0.5:8786") == ("address", "tcp://10.0.0.5:8786")
    assert cluster.parse_scheduler(" head.lab:8786 ") == ("address", "head.lab:8786")


@pytest.mark.parametrize("bad", ["", "local:0", "local:two", "local", None, 8786])
def test_parse_scheduler_rejects_what_is_not_an_address_or_local_n(bad):
    with pytest.raises(ValueError, match="scheduler") as info:
        cluster.parse_scheduler(bad)
    assert repr(bad) in str(info.value)


def test_run_grid_refuses_jobs_with_a_scheduler_before_doing_anything(tmp_path):
    with pytest.raises(ValueError, match="jobs"):
        rp.run_grid(CONFIG, str(tmp_path), jobs=2, scheduler="local:2", log=quiet)
    with pytest.raises(ValueError, match="local:0"):
        rp.run_grid(CONFIG, str(tmp_path), scheduler="local:0", log=quiet)
    assert not (tmp_path / "runs").exists()


def test_cli_reports_a_bad_scheduler_in_one_line(capsys, tmp_path):
    from qavoid.cli import main

    assert main(["reproduce", "--scheduler", "local:0", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("qavoid reproduce: error: scheduler local:N")


def test_an_unreachable_scheduler_is_an_oserror_naming_the_address(tmp_path, monkeypatch):
    # the address is probed before any connection of Dask's: a refused port fails when the probe
    # gives up (its real 8 s bound is waited once, by test_reliability_cluster's CLI test)
    monkeypatch.setattr(cluster, "PROBE_TIMEOUT_S", 1.0)
    with socket.socket() as s:  # a port nobody listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{s.getsockname()[1]}"
        with pytest.raises(OSError, match=re.escape(address)):
            rp.run_grid(CONFIG, str(tmp_path), scheduler=address, log=quiet)


def test_without_a_scheduler_dask_is_never_imported(tmp_path):
    code = ("import sys, qavoid.reproduce as rp\n"
            "assert 'dask' not in sys.modules, 'import'\n"
            "config = rp.ReproduceConfig(iterations=200, seeds=1, sensors=(3,), batch_sizes=(100,), "
            "buffer_sizes=(50000,), eval_steps=50, drive_study=False, curve_points=0)\n"
            f"results, stats = rp.run_grid(config, {str(tmp_path)!r}, jobs=1, log=lambda line: None)\n"
            "assert len(results) == 2 and not stats['failed'], stats\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


# ---- the same numbers, the cache --------------------------------------------------------------

def test_local_cluster_gives_results_json_and_cache_identical_to_local_processes(local_run, local_results,
                                                                                  tmp_path):
    out = tmp_path / "cluster"
    lines = []
    rp.reproduce(CONFIG, str(out), log=lines.append, scheduler="local:2")
    on_cluster = json.loads((out / "results.json").read_text())
    assert on_cluster["stats"]["scheduler"] == "local:2" and on_cluster["stats"]["jobs"] == 2
    assert len(on_cluster["runs"]) == N_RUNS and on_cluster["stats"]["failed"] == []
    assert numbers(on_cluster) == numbers(local_results)
    # the same cache: the same files, records and model arrays; no model file for a baseline
    assert cache(out / "runs") == cache(local_run / "runs")
    assert sorted(p.name for p in (out / "runs").glob("*.npz")) == sorted(
        f"{s.key()}.npz" for s in CONFIG.runs() if not s.is_baseline)
    # the numbers are real: every run was evaluated for every step, the MLPs learnt, each
    # trained run has its driving curve (2 points), the baselines none and no training
    by_agent = {}
    for r in on_cluster["runs"]:
        by_agent.setdefault(r["spec"]["agent"], []).append(r)
    assert sorted(by_agent) == ["lane-keeper", "mlpq", "qtable", "reflex", "rocking"]
    assert all(r["report"]["steps"] == TINY["eval_steps"] for r in on_cluster["runs"])
    assert all(any(v is not None for v in r["loss_curve"]) for r in by_agent["mlpq"])
    assert {r["label"].split()[-1] for r in by_agent["qtable"] + by_agent["mlpq"]} == {"seed0", "progress"}
    for r in by_agent["qtable"] + by_agent["mlpq"]:
        assert r["drive_curve"]["iteration"] == [TINY["iterations"] // 2, TINY["iterations"]] and len(r["drive_curve"]["crashes_per_km"]) == 2
    for name in ("reflex", "lane-keeper", "rocking"):
        (r,) = by_agent[name]
        assert (r["model"], r["drive_curve"], r["loss_curve"], r["spec"]["iterations"]) == (None, {}, [], 0)
    assert on_cluster["drive_checks"] and on_cluster["drive_checks"] == local_results["drive_checks"]
    assert any("eta" in line and f"1/{N_RUNS}" in line for line in lines)  # progress as in the local path

    # everything cached: nothing is submitted, no cluster is even started
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    results, stats = rp.run_grid(CONFIG, str(out), log=quiet, scheduler="local:2")
    assert (stats["cached"], stats["trained"], stats["jobs"]) == (N_RUNS, 0, 0)
    assert {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()} == stamps


def test_a_baseline_run_on_a_worker_sends_back_no_model_and_the_local_numbers(tmp_path):
    (spec,) = [s for s in CONFIG.runs() if s.agent == "reflex"]
    result, error, model, version = cluster.train_on_worker(spec)  # what a worker runs, here
    assert (error, model) == (None, None) and result["model"] is None
    local = rp.run_one(spec, str(tmp_path))
    assert numbers(result) == numbers(local) and os.listdir(tmp_path) == [f"{spec.key()}.json"]


def test_ctrl_c_cancels_the_runs_and_the_sweep_resumes_from_the_cache(shared_cluster, local_results, tmp_path):
    local, client = shared_cluster

    def interrupt_after_the_first_run(line):
        if f"1/{N_RUNS}" in line:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        rp.run_grid(CONFIG, str(tmp_path), log=interrupt_after_the_first_run, scheduler=local.scheduler_address)
    deadline = time.monotonic() + TIMEOUT_S
    while client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks)) == 0  # no run left behind
    cached = sorted(p.name for p in (tmp_path / "runs").glob("*.json"))
    assert len(cached) == 1  # the run that came back was written at once

    lines = []
    results, stats = rp.run_grid(CONFIG, str(tmp_path), log=lines.append, scheduler=local.scheduler_address)
    assert (stats["cached"], stats["trained"], stats["failed"]) == (1, N_RUNS - 1, [])
    assert f"1 cached (skipped), {N_RUNS - 1} to train" in lines[0]
    assert numbers(results) == numbers(local_results["runs"])


# ---- dying workers ----------------------------------------------------------------------------

def test_a_run_whose_worker_is_killed_is_retried_elsewhere_and_gives_the_same_numbers(
        dying_cluster, local_results, tmp_path):
    local, client = dying_cluster
    key, spec = mlp_key()
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=lambda: killed.extend(kill_worker_running(client, key, 1, stop)))
    killer.start()
    try:
        results, stats = rp.run_grid(CONFIG, str(tmp_path), log=quiet, scheduler=local.scheduler_address)
    finally:
        stop.set()
        killer.join(TIMEOUT_S)
    assert len(killed) == 1, "the MLP run was never seen running, so no worker was killed"
    assert stats["failed"] == [] and len(results) == N_RUNS
    assert numbers(results) == numbers(local_results["runs"])


def test_a_run_whose_worker_dies_twice_is_reported_failed_and_the_rest_completes(dying_cluster, tmp_path):
    local, client = dying_cluster
    key, spec = mlp_key()
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=lambda: killed.extend(kill_worker_running(client, key, 2, stop)))
    killer.start()
    try:
        out = rp.reproduce(CONFIG, str(tmp_path), log=quiet, scheduler=local.scheduler_address)
    finally:
        stop.set()
        killer.join(TIMEOUT_S)
    assert len(killed) == 2 and killed[0] != killed[1]
    (failure,) = out["stats"]["failed"]
    assert failure.startswith(spec.label()) and "died 2 times" in failure
    data = json.loads((tmp_path / "results.json").read_text())
    # the rest of the grid completed
    assert [r["key"] for r in data["runs"]] == [s.key() for s in CONFIG.runs() if s != spec]
    report = (tmp_path / "report.md").read_text()
    assert "## Failed runs" in report and spec.label() in report
    # the scheduler's own settings are back as they were (dask's defaults)
    assert client.run_on_scheduler(
        lambda dask_scheduler: (dask_scheduler.allowed_failures, dask_scheduler.WORKER_SATURATION)) == (3, 1.1)


# ---- the docs' commands -------------------------------------------------------------------------

def documented_commands():
    """The shell lines of the few-machines example in chapter 05 (scheduler, worker, reproduce)."""
    text = DOCS.read_text()
    section = text[text.index("### Running the grid on a cluster"):]
    block = re.search(r"^```sh\n(.*?)^```", section, re.S | re.M).group(1)
    lines = [shlex.split(line) for line in block.splitlines() if line.strip()]
    assert [line[:2] for line in lines] == [["dask", "scheduler"], ["dask", "worker"], ["qavoid", "reproduce"]]
    return lines


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def executable(name):
    script = pathlib.Path(sys.executable).parent / name
    return [str(script)] if script.exists() else [sys.executable, "-m", name]


def test_the_documented_scheduler_and_worker_commands_run_the_grid(local_results, tmp_path):
    port = str(free_port())

    def here(args):  # the documented command on this machine: head.lab is 127.0.0.1
        args = [a.replace("head.lab", "127.0.0.1").replace("8786", port) for a in args]
        return executable(args[0]) + args[1:]

    scheduler_cmd, worker_cmd, reproduce_cmd = documented_commands()
    # listen on loopback only and serve no dashboards: nothing here is reachable from outside
    servers = [here(scheduler_cmd) + ["--no-dashboard"],
               here(worker_cmd) + ["--host", "127.0.0.1", "--no-dashboard"]]
    # the workers' profiler off, as the chapter advises under these commands
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg",
               DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED="False")
    logs = [open(tmp_path / f"server{i}.log", "w") for i in range(2)]
    procs = []
    try:
        for cmd, log in zip(servers, logs):
            procs.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                          start_new_session=True))  # its workers die with it below
        tiny = ["--seeds", "1", "--iterations", str(TINY["iterations"]), "--sensors", "3", "--batch-sizes", "100",
                "--buffer-sizes", "50000", "--eval-steps", str(TINY["eval_steps"]),
                "--gif-steps", str(TINY["gif_steps"]), "--drive-study", "true",
                "--curve-points", str(TINY["curve_points"]), "--out", str(tmp_path / "out")]
        done = subprocess.run(here(reproduce_cmd) + tiny, capture_output=True, text=True, env=env,
                              timeout=TIMEOUT_S)
        assert done.returncode == 0, done.stderr + "".join((tmp_path / f"server{i}.log").read_text() for i in range(2))
        assert f"{N_RUNS} runs: 0 skipped" in done.stdout and f"through tcp://127.0.0.1:{port}" in done.stderr
        on_cluster = json.loads((tmp_path / "out" / "results.json").read_text())
        assert numbers(on_cluster) == numbers(local_results)
    finally:
        for proc in reversed(procs):
            os.killpg(proc.pid, signal.SIGTERM)
        for proc in reversed(procs):
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=30)
        for log in logs:
            log.close()
