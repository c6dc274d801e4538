"""Loopback ports for the bench, benchmarks and tests that start their own servers."""

from __future__ import annotations

import socket


def free_local_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (``socket.SOCK_STREAM`` TCP or
    ``socket.SOCK_DGRAM`` UDP), for benchmarks and tests that start their own servers."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_free(port: int, kind: int = socket.SOCK_STREAM, host: str = "127.0.0.1") -> bool:
    """Whether ``port`` on ``host`` can be bound now (``socket.SOCK_STREAM`` TCP, with
    SO_REUSEADDR so a port in TIME_WAIT counts as free, as a server restarting on it would
    bind it; or ``socket.SOCK_DGRAM`` UDP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
            return True
        except OSError:
            return False
