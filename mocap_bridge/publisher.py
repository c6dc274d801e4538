"""The zenoh publishers of mocap frames and the bridge's status, with their QoS.

The bridge publishes through them, and so do ``slung sim`` when it stands in for the bridge
and SIH's truth publisher (one declaration of the real-time QoS, and of the frames' source
identity, for all).
"""

from __future__ import annotations

from slung_wire import codec, keys
from slung_wire.sources import SN_MODULUS, entity_id


def have_source_info() -> bool:
    """True when the installed zenoh can put and read source info (``zenoh.SourceInfo``)."""
    import zenoh

    return hasattr(zenoh, "SourceInfo")


class FramePublisher:
    """The frame publisher: a zenoh publisher whose every ``put`` carries zenoh's source info,
    this publisher's entity id and a sequence number from 0, one more per sample
    (:mod:`slung_wire.sources`), so a subscriber can tell this publisher from any other on
    the same key. With a zenoh that has no source-info API the samples go without it.

    ``put(payload)`` and ``undeclare()`` as on the zenoh publisher; :attr:`source_id` is the
    identity text subscribers see (None without source info)."""

    __slots__ = ("_pub", "_gid", "_info", "sn", "source_id")

    def __init__(self, publisher):
        import zenoh

        self._pub = publisher
        self._info = getattr(zenoh, "SourceInfo", None)
        self._gid = getattr(publisher, "id", None) if self._info is not None else None
        if self._gid is None:
            self._info = None
        #: the sequence number of the next sample
        self.sn = 0
        self.source_id: str | None = entity_id(publisher) if self._info is not None else None

    def put(self, payload) -> None:
        if self._info is None:
            self._pub.put(payload)
            return
        sn = self.sn
        self.sn = (sn + 1) % SN_MODULUS
        self._pub.put(payload, source_info=self._info(self._gid, sn))

    def undeclare(self) -> None:
        self._pub.undeclare()


def declare_frame_publisher(session, prefix: str = keys.DEFAULT_PREFIX) -> FramePublisher:
    """The frame publisher with the real-time QoS: ``<prefix>/mocap/frame``, encoding
    :data:`codec.ENCODING`, congestion control DROP (a stale pose is worthless, never block),
    priority REAL_TIME, express (no batching), each sample with this publisher's source info
    (:class:`FramePublisher`). ``slung sim`` uses it to publish frames directly; put
    ``codec.encode_frame(frame)`` on it."""
    import zenoh

    return FramePublisher(session.declare_publisher(
        keys.frame_key(prefix), encoding=zenoh.Encoding(codec.ENCODING),
        congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=True))


def declare_status_publisher(session, prefix: str = keys.DEFAULT_PREFIX):
    """The bridge's status publisher: ``<prefix>/mocap/status``, JSON, congestion control DROP."""
    import zenoh

    return session.declare_publisher(
        keys.status_key(prefix), encoding=zenoh.Encoding("application/json"),
        congestion_control=zenoh.CongestionControl.DROP)
