"""Loopback ports for the bench, benchmarks and tests that start their own servers."""

from __future__ import annotations

import socket


def free_local_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (``socket.SOCK_STREAM`` TCP or
    ``socket.SOCK_DGRAM`` UDP), for benchmarks and tests that start their own servers."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def parse_host_port(text: str, option: str, *, default_port: int | None = None,
                    min_port: int = 0) -> tuple[str, int]:
    """``HOST:PORT`` (or ``HOST`` alone when ``default_port`` is given) -> ``(host, port)``.

    ``min_port`` is 0 where the OS may pick the port (a bind address) and 1 where a peer is
    addressed. ValueError naming ``option`` and the text otherwise; an IPv6 host keeps its
    colons (the port is after the last one)."""
    host, colon, port = text.rpartition(":")
    form = "HOST[:PORT]" if default_port is not None else "HOST:PORT"
    if not colon:
        if default_port is None or not text:
            raise ValueError(f"{option} {text!r}: expected {form}")
        return text, default_port
    if not host:
        raise ValueError(f"{option} {text!r}: expected {form}")
    if not port.isdigit():
        raise ValueError(f"{option} {text!r}: expected {form}, the port an integer")
    p = int(port)
    if not min_port <= p <= 65535:
        raise ValueError(f"{option} {text!r}: port outside {min_port}..65535")
    return host, p
