"""The grid on a Dask cluster: the same numbers as local processes, the cache, dying workers, Ctrl-C.

Everything runs on 127.0.0.1 only, on a grid of two tiny runs (a Q-table and an MLP, 3 sensors,
1 seed), and every process a test starts is ended by it.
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

TINY = dict(iterations=1_500, seeds=1, sensors=(3,), batch_sizes=(100,), buffer_sizes=(50_000,),
            eval_steps=300, gif_steps=10)
CONFIG = rp.ReproduceConfig(**TINY)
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
def local_results(tmp_path_factory):
    """results.json of the tiny grid trained by the local worker processes (the reference)."""
    out = tmp_path_factory.mktemp("local")
    rp.reproduce(CONFIG, str(out), jobs=2, log=quiet)
    return json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def dying_cluster():
    """Two single-threaded worker processes that each take exactly one run at a time.

    (``worker-saturation`` 1.0: a worker holds only the run it executes, so killing it touches
    that run alone.)
    """
    import dask

    with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
        local = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                         dashboard_address=None)
    client = distributed.Client(local)
    yield local, client
    client.close()
    local.close()


def kill_worker_running(client, key, times, stop):
    """SIGKILL the worker process running task ``key``, ``times`` times (each a different worker).

    Returns the addresses killed. Stops early when ``stop`` is set or after TIMEOUT_S.
    """
    killed, deadline = [], time.monotonic() + TIMEOUT_S
    while len(killed) < times and not stop.is_set() and time.monotonic() < deadline:
        for address, keys in client.processing().items():
            if key in keys and address not in killed:
                try:
                    pid = client.run(os.getpid, workers=[address])[address]
                except Exception:  # noqa: BLE001 (the worker went away meanwhile: look again)
                    continue
                os.kill(pid, signal.SIGKILL)
                killed.append(address)
        time.sleep(0.02)
    return killed


def mlp_key():
    (spec,) = [s for s in CONFIG.runs() if s.agent == "mlpq"]
    return f"qavoid-run-{spec.key()}", spec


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
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 2)
    with socket.socket() as s:  # a port nobody listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{s.getsockname()[1]}"
        with pytest.raises(OSError, match=re.escape(address)):
            rp.run_grid(CONFIG, str(tmp_path), scheduler=address, log=quiet)


def test_without_a_scheduler_dask_is_never_imported(tmp_path):
    code = ("import sys, qavoid.reproduce as rp\n"
            "assert 'dask' not in sys.modules, 'import'\n"
            "config = rp.ReproduceConfig(iterations=200, seeds=1, sensors=(3,), batch_sizes=(100,), "
            "buffer_sizes=(50000,), eval_steps=50)\n"
            f"results, stats = rp.run_grid(config, {str(tmp_path)!r}, jobs=1, log=lambda line: None)\n"
            "assert len(results) == 2 and not stats['failed'], stats\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


# ---- the same numbers, the cache --------------------------------------------------------------

def test_local_cluster_gives_results_json_identical_to_local_processes(local_results, tmp_path):
    out = tmp_path / "cluster"
    lines = []
    rp.reproduce(CONFIG, str(out), log=lines.append, scheduler="local:2")
    on_cluster = json.loads((out / "results.json").read_text())
    assert on_cluster["stats"]["scheduler"] == "local:2" and on_cluster["stats"]["jobs"] == 2
    assert numbers(on_cluster) == numbers(local_results)
    # the numbers are real: the MLP learnt, and both runs were evaluated for every step
    assert all(r["report"]["steps"] == TINY["eval_steps"] for r in on_cluster["runs"])
    assert any(v is not None for r in on_cluster["runs"] if r["spec"]["agent"] == "mlpq" for v in r["loss_curve"])
    assert any("eta" in line and "1/2" in line for line in lines)  # progress as in the local path

    # everything cached: nothing is submitted, no cluster is even started
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    results, stats = rp.run_grid(CONFIG, str(out), log=quiet, scheduler="local:2")
    assert (stats["cached"], stats["trained"], stats["jobs"]) == (2, 0, 0)
    assert {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()} == stamps


def test_ctrl_c_cancels_the_runs_and_the_sweep_resumes_from_the_cache(dying_cluster, local_results, tmp_path):
    local, client = dying_cluster

    def interrupt_after_the_first_run(line):
        if "1/2" in line:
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
    assert (stats["cached"], stats["trained"], stats["failed"]) == (1, 1, [])
    assert "1 cached (skipped), 1 to train" in lines[0]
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
    assert stats["failed"] == [] and len(results) == 2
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
    assert [r["spec"]["agent"] for r in data["runs"]] == ["qtable"]  # the rest of the grid completed
    report = (tmp_path / "report.md").read_text()
    assert "## Failed runs" in report and spec.label() in report
    # the scheduler's own setting is back as it was (dask's default)
    assert client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures) == 3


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
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg")
    logs = [open(tmp_path / f"server{i}.log", "w") for i in range(2)]
    procs = []
    try:
        for cmd, log in zip(servers, logs):
            procs.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                          start_new_session=True))  # its workers die with it below
        tiny = ["--seeds", "1", "--iterations", str(TINY["iterations"]), "--sensors", "3", "--batch-sizes", "100",
                "--buffer-sizes", "50000", "--eval-steps", str(TINY["eval_steps"]),
                "--gif-steps", str(TINY["gif_steps"]), "--out", str(tmp_path / "out")]
        done = subprocess.run(here(reproduce_cmd) + tiny, capture_output=True, text=True, env=env,
                              timeout=TIMEOUT_S)
        assert done.returncode == 0, done.stderr + "".join((tmp_path / f"server{i}.log").read_text() for i in range(2))
        assert "2 runs: 0 skipped" in done.stdout and f"through tcp://127.0.0.1:{port}" in done.stderr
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
