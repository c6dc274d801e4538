"""`slung montecarlo --cluster`: the same campaign on a Dask distributed scheduler with two
worker processes (started here on 127.0.0.1) gives the runs of a local campaign bit for bit."""

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")

from app.plumbing.jsonsafe import json_safe
from app.plumbing.net import free_local_port
from sim.scenarios.montecarlo import run_montecarlo


REPO = Path(__file__).resolve().parents[1]
SHORT_HOVER = """
[scenario]
initial = "hanging"
load_start_m = [0.0, 0.0, 1.5]
[disturbance]
thrust_bias_n = 0.1
[mission]
start = "hanging"
[mission.reference]
kind = "hold"
position_m = [0.0, 0.0, 1.5]
duration_s = 2.0
"""


def _same(a, b) -> bool:
    """Exact equality, NaN equal to NaN (a run that never tracked has NaN errors)."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _stop(procs):
    """The workers first (they close at once while their scheduler is there to take their
    leave), then the scheduler."""
    _terminate(procs[1:])
    _terminate(procs[:1])


def _terminate(procs):
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A `dask scheduler` and two single-threaded `dask worker` processes on 127.0.0.1."""
    port = free_local_port()
    addr = f"tcp://127.0.0.1:{port}"
    logs = tmp_path_factory.mktemp("dask")
    procs = []
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(port),
             "--no-dashboard"], cwd=REPO, env=_env(), stdout=open(logs / "scheduler.log", "w"), stderr=subprocess.STDOUT))
        for k in range(2):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", addr, "--host", "127.0.0.1", "--nworkers", "1",
                 "--nthreads", "1", "--no-dashboard", "--name", f"w{k}"],
                cwd=REPO, env=_env(), stdout=open(logs / f"worker{k}.log", "w"), stderr=subprocess.STDOUT))
        from distributed import Client

        deadline = time.monotonic() + 90
        while True:
            try:
                with Client(addr, timeout=5, set_as_default=False) as c:
                    c.wait_for_workers(2, timeout=max(1.0, deadline - time.monotonic()))
                    break
            except (OSError, TimeoutError) as e:
                if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                    raise RuntimeError("dask cluster did not start: " + (logs / "scheduler.log").read_text()[-2000:]) from e
                time.sleep(0.5)
        yield addr
    finally:
        _stop(procs)


@pytest.fixture()
def short_hover(tmp_path):
    p = tmp_path / "short-hover.toml"
    p.write_text(SHORT_HOVER)
    return str(p)


@pytest.mark.realtime     # the cluster's processes
def test_cluster_campaign_equals_the_local_one(cluster, short_hover, tmp_path):
    local = run_montecarlo(short_hover, runs=3, seed=11, duration_s=5.0, progress=False)
    out = tmp_path / "mc.json"
    r = subprocess.run([sys.executable, "-m", "app.cli", "montecarlo", short_hover, "--runs", "3", "--seed", "11",
                        "--duration", "5", "--cluster", cluster, "--json", str(out), "--no-progress"],
                       cwd=REPO, env=_env(), capture_output=True, text=True, timeout=240)
    assert r.returncode in (0, 1), r.stderr
    remote = json.loads(out.read_text())
    assert remote["cluster"] == cluster and local["cluster"] is None
    assert [p["run"] for p in remote["per_run"]] == [0, 1, 2]
    # every run, every figure and every drawn value identical (JSON round trip of the local one)
    local_j = json.loads(json.dumps(json_safe(local)))  # as `--json` writes it: NaN -> null
    for a, b in zip(remote["per_run"], local_j["per_run"], strict=True):
        assert _same(a, b), (a, b)
    assert any(p["rms_err_m"] is not None and math.isfinite(p["rms_err_m"]) for p in remote["per_run"])
    for k in ("success_rate", "rms_err_m", "max_err_m", "max_swing_deg", "bhat_abs_err_n", "failures", "runs",
              "slack_events_total"):
        assert _same(remote[k], local_j[k]), k


@pytest.mark.realtime
def test_cluster_has_two_worker_processes(cluster):
    # two separate worker processes, neither of them this one
    from distributed import Client

    with Client(cluster, timeout=10, set_as_default=False) as c:
        assert len(c.scheduler_info()["workers"]) == 2
        pids = set(c.run(os.getpid).values())
    assert len(pids) == 2 and os.getpid() not in pids


# no cluster, no real-time process: one-line refusals of the command, with the simulated-time tests
def test_cluster_address_errors_are_one_line_exit_2(short_hover):
    dead = f"tcp://127.0.0.1:{free_local_port()}"
    for addr, needle in (("nonsense", "not a scheduler address"), (dead, "no Dask scheduler answers at")):
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "app.cli", "montecarlo", short_hover, "--runs", "1",
                            "--cluster", addr, "--cluster-timeout", "1", "--no-progress"], cwd=REPO, env=_env(), capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        assert needle in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert time.monotonic() - t0 < 60
