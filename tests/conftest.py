"""Fixtures several test files share."""

from __future__ import annotations

import socket

import pytest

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
