"""Fixtures several test files share (``slung`` processes started and always stopped, zenoh
sessions) and the ``realtime`` marker for tests using those. The helpers they are built on,
and the others the test files share, are in tests/helpers.py (``from helpers import ...``).
(Free ports: :func:`app.plumbing.net.free_local_port`.)

A test that starts real-time processes or servers, or depends on wall-clock timing, is marked
``realtime`` (``pytestmark`` in its module): `make test` runs these one at a time at normal
priority, the others beside them with pytest-xdist at nice 19, and the one-minute soak (marker
``soak``) alone after both. Tests running in parallel share nothing fixed: files go to
``tmp_path``, ports come from ``free_local_port``."""

from __future__ import annotations

import socket

import pytest
from helpers import CliProcess

from app.plumbing.net import free_local_port
from mocap_bridge.zenoh_config import ZenohSettings, open_session

#: The bridge publishes with congestion control DROP: zenoh drops a sample when its TX queue
#: stays full for ``wait_before_drop`` (1 ms by default), and a loaded 2-core CI machine can
#: keep zenoh's TX thread off the CPU that long, losing frames on loopback. Tests that count
#: every frame use sessions that wait up to 0.5 s instead (same QoS otherwise).
LOOPBACK_ZENOH_JSON5 = """{
  listen: { endpoints: [] }, connect: { endpoints: [] },
  transport: { link: { tx: { queue: { congestion_control: { drop: { wait_before_drop: 500000 } } } } } },
}"""


# ---- the realtime marker ------------------------------------------------------------------------
#: Fixtures that start real-time processes or servers: a test that uses one is ``realtime``
#: whether or not its module says so (`make test` runs those serially, the rest with pytest-xdist).
REALTIME_FIXTURES = frozenset({"cli_process", "zenoh_pair"})


#: Test files that fly whole benches (simulator, bridge and app processes): run after the other
#: tests of a session. In `make test` the real-time part then flies them minutes in, when the
#: simulated-time part beside it has compiled the numba kernels into the cache (a fresh clone
#: has none) and is ending, rather than compiling them itself in its first flights at normal
#: priority; the order of everything else is unchanged.
FLIGHT_FILES = ("test_bare_flight.py", "test_bench_e2e.py", "test_faults.py", "test_runtime_flight.py",
                "test_soak.py", "test_px4_sitl.py", "test_px4_hil_sitl.py")


@pytest.hookimpl(tryfirst=True)     # before ``-m`` selects on the markers
def pytest_collection_modifyitems(config, items):
    for item in items:
        if REALTIME_FIXTURES.intersection(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.realtime)
    items.sort(key=lambda item: item.path.name in FLIGHT_FILES)     # stable: the order otherwise kept


@pytest.fixture(scope="module")
def zenoh_pair(tmp_path_factory):
    """Two zenoh sessions linked over loopback TCP (publisher listens, subscriber connects),
    multicast and gossip scouting off; closed at the end of the module."""
    conf = tmp_path_factory.mktemp("zenoh") / "loopback.json5"
    conf.write_text(LOOPBACK_ZENOH_JSON5)
    ep = f"tcp/127.0.0.1:{free_local_port(socket.SOCK_STREAM)}"
    pub = open_session(ZenohSettings(listen=(ep,), config_file=str(conf)))
    try:
        sub = open_session(ZenohSettings(connect=(ep,), config_file=str(conf)))
        try:
            yield pub, sub
        finally:
            sub.close()
    finally:
        pub.close()


@pytest.fixture
def cli_process(tmp_path):
    """Start ``slung ARGS`` as a :class:`CliProcess` (output in tmp_path/NAME, default
    ``cli-K.txt``); every process started is killed at the end of the test."""
    started: list[CliProcess] = []

    def start(*args: str, log_name: str | None = None, env: dict | None = None) -> CliProcess:
        p = CliProcess(*args, log_path=tmp_path / (log_name or f"cli-{len(started)}.txt"), env=env)
        started.append(p)
        return p

    yield start
    for p in started:
        p.stop()
