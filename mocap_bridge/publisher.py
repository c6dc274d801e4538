"""The zenoh publishers of mocap frames and the bridge's status, with their QoS.

The bridge publishes through them, and so does ``slung sim`` when it stands in for the bridge
(one declaration of the real-time QoS for both).
"""

from __future__ import annotations

from mocap_bridge import codec, keys


def declare_frame_publisher(session, prefix: str = keys.DEFAULT_PREFIX):
    """The frame publisher with the real-time QoS: ``<prefix>/mocap/frame``, encoding
    :data:`codec.ENCODING`, congestion control DROP (a stale pose is worthless, never block),
    priority REAL_TIME, express (no batching). ``slung sim`` uses it to publish frames
    directly; put ``codec.encode_frame(frame)`` on it."""
    import zenoh

    return session.declare_publisher(
        keys.frame_key(prefix), encoding=zenoh.Encoding(codec.ENCODING),
        congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=True)


def declare_status_publisher(session, prefix: str = keys.DEFAULT_PREFIX):
    """The bridge's status publisher: ``<prefix>/mocap/status``, JSON, congestion control DROP."""
    import zenoh

    return session.declare_publisher(
        keys.status_key(prefix), encoding=zenoh.Encoding("application/json"),
        congestion_control=zenoh.CongestionControl.DROP)
