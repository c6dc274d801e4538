"""Who published a mocap frame: the publisher's zenoh identity and its per-publisher sequence.

Every frame publisher of the project (:func:`mocap_bridge.publisher.declare_frame_publisher`:
the bridge, ``slung sim --mocap zenoh``, SIH's truth publisher) puts each sample with zenoh's
own *source info*: the publisher's entity id (``<zenoh session id>/<entity id>``, unique per
publisher and per process run) and a sequence number that starts at 0 and grows by one per
sample (modulo 2**32, zenoh's ``u32``). The payload is unchanged (:mod:`slung_wire.codec`
schema v1): the identity travels in zenoh's sample metadata, beside the payload, through
peers and routers alike.

A subscriber reads it back with :func:`sample_source`. A sample without source info (a
publisher that is not the project's, or a zenoh without the API) has no identity: ``None``.

What the identity does and does not prove: any client that holds the credentials can put a
sample with any source info (zenoh does not sign it). It tells *honest* publishers apart (a
second bridge, a replay tool, a test publisher left running), and a forger who copies the
bridge's id cannot also keep its sequence: the two sequences interleave, and one of them goes
backwards (:class:`app.runtime.mocap_in.SourceTracker`).
"""

from __future__ import annotations

#: zenoh's source sequence numbers are u32
SN_MODULUS = 2**32
_HALF = SN_MODULUS // 2


def format_id(zid, eid) -> str:
    """The text of a publisher's identity: ``<zenoh session id>/<entity id>``."""
    return f"{zid}/{eid}"


def entity_id(entity) -> str | None:
    """The identity text of a zenoh publisher (or anything with an ``id`` EntityGlobalId)."""
    gid = getattr(entity, "id", None)
    if gid is None:
        return None
    return format_id(gid.zid, gid.eid)


def sample_source(sample) -> tuple[str, int] | None:
    """``(publisher id, sequence number)`` of a received zenoh sample, or None when it carries
    no source info. About a microsecond: cheap enough for every frame."""
    si = getattr(sample, "source_info", None)
    if si is None:
        return None
    gid = si.source_id
    return format_id(gid.zid, gid.eid), int(si.source_sn)


def sn_step(last: int, sn: int) -> int:
    """How far sequence number ``sn`` is after ``last`` on the u32 circle: 1 for the next one,
    > 1 after lost samples, 0 for a repeat, negative when ``sn`` is before ``last``."""
    d = (sn - last) % SN_MODULUS
    return d - SN_MODULUS if d >= _HALF else d
