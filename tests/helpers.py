"""Helpers shared by the test files (``from helpers import ...``: pytest puts tests/ on the
import path): derivative checks, random quaternions, ``slung`` processes started and always
stopped, a qtm-rt stream, :func:`wait_until` for a condition instead of a fixed sleep. The
fixtures built on them (``cli_process``, ``zenoh_pair``) are in conftest.py."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import TypeVar
from collections.abc import Callable

import numpy as np
import pytest
import psutil

T = TypeVar("T")


def wait_until(predicate: Callable[[], T], timeout: float, interval: float = 0.02) -> T:
    """Call ``predicate`` every ``interval`` [s] until it returns something true, and return
    that; past ``timeout`` [s] (monotonic clock) its last value, false, is returned, so a test
    asserts on it (``assert wait_until(lambda: x.done, 5.0)``). For synchronising with another
    thread or process: it waits only as long as the condition takes, where a fixed sleep either
    wastes time or is too short on a loaded machine."""
    t_end = time.monotonic() + timeout
    while True:
        v = predicate()
        if v or time.monotonic() >= t_end:
            return v
        time.sleep(interval)

#: The smallest mission the README allows: a hold, every other table left to its defaults.
SMALLEST_MISSION = """
[mission.reference]
kind = "hold"
position_m = [0.0, 0.0, 1.0]
duration_s = 5.0
"""


def alive(pids) -> list[int]:
    """The processes of ``pids`` still running (a zombie counts as gone)."""
    out = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.append(pid)
        except psutil.NoSuchProcess:
            pass
    return out


async def qtm_stream(port: int, component: str, n: int = 20, timeout_s: float = 5.0):
    """Connect the real qtm-rt client to a QTM-protocol server on 127.0.0.1:``port``, read the
    general/6d/3d parameters, and stream ``component`` until ``n`` packets (or ``timeout_s``).
    Returns (parsed parameters, packets)."""
    import asyncio
    import time

    import qtm_rt

    from mocap_bridge.qtm_parameters import parse_parameters

    conn = await qtm_rt.connect("127.0.0.1", port=port, version="1.25", timeout=5)
    assert conn is not None
    params = parse_parameters(await conn.get_parameters(["general", "6d", "3d"]))
    got = []
    await conn.stream_frames(frames="allframes", components=[component], on_packet=got.append)
    t_end = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < t_end:
        await asyncio.sleep(0.02)
    await conn.stream_frames_stop()
    conn.disconnect()
    return params, got


# ---- derivative checks --------------------------------------------------------------------------

def central_difference(f, x: float, h: float):
    """(f(x + h) - f(x - h)) / 2h: the derivative of ``f`` at scalar ``x`` (O(h^2) error);
    ``f`` may return a scalar or an array."""
    return (np.asarray(f(x + h), dtype=float) - np.asarray(f(x - h), dtype=float)) / (2.0 * h)


def numeric_jacobian(f, x, h: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian d f / d x of ``f``: R^n -> R^m at ``x``, shape (m, n)."""
    x = np.asarray(x, dtype=float)
    cols = []
    for j in range(x.size):
        dx = np.zeros_like(x)
        dx.flat[j] = h
        cols.append(((np.asarray(f(x + dx), dtype=float) - np.asarray(f(x - dx), dtype=float)) / (2.0 * h)).ravel())
    return np.stack(cols, axis=1)


#: The fields of a reference sample, each the time derivative of the one before.
REF_FIELDS = ("pos_m", "vel_m_s", "acc_m_s2", "jerk_m_s3", "snap_m_s4")


def assert_reference_derivatives(ref, times, *, h: float, atol: float, rtol: float = 0.0,
                                 atol_relative: bool = False) -> None:
    """Each of vel, acc, jerk, snap of ``ref.sample(t)`` is the central difference of the field
    before it, at every t of ``times``. ``atol_relative``: ``atol`` is scaled by
    max(1, |difference|) (for fast references)."""
    for t in times:
        s, sp, sm = ref.sample(t), ref.sample(t + h), ref.sample(t - h)
        for k in range(4):
            fd = (np.asarray(getattr(sp, REF_FIELDS[k])) - np.asarray(getattr(sm, REF_FIELDS[k]))) / (2.0 * h)
            tol = atol * max(1.0, float(np.abs(fd).max())) if atol_relative else atol
            np.testing.assert_allclose(getattr(s, REF_FIELDS[k + 1]), fd, atol=tol, rtol=rtol,
                                       err_msg=f"{REF_FIELDS[k + 1]} at t={t}")


# ---- random rotations ---------------------------------------------------------------------------

def random_unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` unit quaternions (w, x, y, z), uniform over the rotations (normalised 4-D
    Gaussians), shape (n, 4)."""
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


# ---- slung processes ----------------------------------------------------------------------------

REPO = Path(__file__).resolve().parents[1]


def assert_every_message_valid(log) -> None:
    """Every message of a read flight log (:func:`app.flightlog.reader.read_log`) is valid
    against its channel's JSON schema (itself a valid Draft 2020-12 schema), and every message
    of the file was checked."""
    import jsonschema

    from app.flightlog import schemas

    n = 0
    for topic in log.topics:
        ch = log[topic]
        # the canonical schema (the log holds the copy the Foxglove app reads, nulls as "nullable")
        spec = schemas.spec_for_topic(topic)
        schema = spec.schema if spec is not None else ch.schema
        jsonschema.Draft202012Validator.check_schema(schema)
        v = jsonschema.Draft202012Validator(schema)
        for rec in ch.records:
            errs = list(v.iter_errors(rec))
            assert not errs, f"{topic}: {errs[0].message}"
            n += 1
    assert n == log.message_count


def floor_mission_toml(description: str, reference: str) -> str:
    """A bench scenario file like sim/scenarios/bench.toml (load on the floor at (0.3, 0), the
    bench's 0.1 N thrust bias, set-down where it started) with its own ``[mission.reference]``
    body (``reference``: TOML lines), for the real-time tests that fly shorter missions."""
    return (f'[scenario]\ndescription = "{description}"\ninitial = "landed"\n'
            'vehicle_start_m = [0.0, 0.0]\nload_start_m = [0.3, 0.0, 0.0]\n\n'
            '[disturbance]\nthrust_bias_n = 0.1\n\n'
            '[mission]\nstart = "floor"\nsetdown_xy_m = [0.3, 0.0]\n\n'
            f'[mission.reference]\n{reference.strip()}\n')


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the process group of ``proc`` (its own, see start_new_session) and reap it."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        pass


def run_cli(*args: str, timeout_s: float, env: dict | None = None, cwd: Path = REPO) -> subprocess.CompletedProcess:
    """``python -m app.cli ARGS`` to its end (cwd = the repository), in its own process group,
    output captured. Past ``timeout_s`` the group is killed and the test fails with the output so
    far; the group is killed whatever happens."""
    cmd = [sys.executable, "-m", "app.cli", *args]
    proc = subprocess.Popen(cmd, cwd=str(cwd), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        _kill_group(proc)
        out, err = proc.communicate()
        raise AssertionError(f"slung {' '.join(args)} did not end within {timeout_s} s:\n{out[-2000:]}\n{err[-2000:]}") \
            from None
    finally:
        _kill_group(proc)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


class CliProcess:
    """``python -m app.cli ARGS`` running in its own process group (cwd = the repository), its
    stdout and stderr in the file ``log_path`` (unbuffered, so it can be read while it runs).
    :meth:`stop` (and leaving ``with``) kills the whole group, also when the test failed."""

    def __init__(self, *args: str, log_path: Path, env: dict | None = None):
        self.args = args
        self.log_path = Path(log_path)
        env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
        self._out = open(self.log_path, "w")
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "app.cli", *args], cwd=str(REPO), env=env,
                                         stdout=self._out, stderr=subprocess.STDOUT, start_new_session=True)
        except BaseException:
            self._out.close()
            raise

    @property
    def pid(self) -> int:
        return self.proc.pid

    def text(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait(self, timeout_s: float) -> int:
        """The exit code; the test fails (with the output's end) if it is still running after
        ``timeout_s``."""
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"slung {' '.join(self.args)} did not end within {timeout_s} s:\n"
                                 f"{self.text()[-3000:]}") from None

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match | None:
        """The first match of ``pattern`` in the output, waiting up to ``timeout_s`` (None when
        the time ran out or the process ended without it)."""
        m = wait_until(lambda: re.search(pattern, self.text()) or self.proc.poll() is not None, timeout_s, 0.2)
        return m if isinstance(m, re.Match) else re.search(pattern, self.text())

    def interrupt(self) -> None:
        """SIGINT to the process itself (Ctrl-C), not to its group."""
        os.kill(self.proc.pid, signal.SIGINT)

    def stop(self) -> None:
        _kill_group(self.proc)
        self._out.close()

    def __enter__(self) -> CliProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def started_benches(new: Callable[..., object], what: str, diagnosis: Callable[[object], str],
                    extra_pids: Callable[[object], list[int]] = lambda bench: []):
    """The body of a bench fixture (``yield from``): yields ``make(*args, **kw)``, which builds a
    bench with ``new``, starts it and fails the test (with ``diagnosis(bench)``) when it does not
    start; at the end every bench made is stopped and its processes (``bench.children``, plus
    ``extra_pids(bench)``) are checked gone within 10 s, whatever the test did."""
    from sim.bench.rig import BenchError

    made: list = []

    def make(*args, **kw):
        b = new(*args, **kw)
        made.append(b)
        try:
            b.start()
        except BenchError as e:
            pytest.fail(f"{what} did not start: {e}\n{diagnosis(b)}")
        return b

    yield make
    pids: list[int] = []
    for b in made:
        pids += [c.pid for c in b.children] + list(extra_pids(b))
        b.stop()
    wait_until(lambda: not alive(pids), 10.0, interval=0.1)
    assert not alive(pids), "processes left behind"


def px4_sitl_marks(px4: str) -> list:
    """The marks of a real-PX4 tier test module (``pytestmark``): px4_sitl, realtime, skipped
    with the reason when ``px4`` (``$SLUNG_PX4_SITL``) is empty."""
    return [pytest.mark.px4_sitl, pytest.mark.realtime,
            pytest.mark.skipif(not px4, reason="SLUNG_PX4_SITL is not set: the real-PX4 tier flies against a PX4 "
                                               "SITL build (SLUNG_PX4_SITL=/path/to/bin/px4 pytest -m px4_sitl)")]
