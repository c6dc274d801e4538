"""Loopback ports for the bench, benchmarks and tests that start their own servers."""

from __future__ import annotations

import socket


def free_local_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (``socket.SOCK_STREAM`` TCP or
    ``socket.SOCK_DGRAM`` UDP), for benchmarks and tests that start their own servers."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
