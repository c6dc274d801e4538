"""FastWriter writes the same bytes as mcap's stock Writer (messages, chunks, indexes, summary)."""

from __future__ import annotations

import io
import random

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from app.flightlog.fast_mcap import FastWriter


def _write(cls, chunk_size: int, seed: int, flush_every: int | None, index_types=IndexType.ALL,
           compression=CompressionType.ZSTD) -> bytes:
    rng = random.Random(seed)
    buf = io.BytesIO()
    w = cls(buf, chunk_size=chunk_size, compression=compression, index_types=index_types)
    w.start(profile="", library="slung test")
    sid = w.register_schema("s", "jsonschema", b"{}")
    chans = [w.register_channel(f"/c{i}", "json", sid) for i in range(5)]
    w.add_metadata("m", {"json": "{}"})
    seqs = [0] * len(chans)
    t = 1_000
    for k in range(3000):
        i = rng.randrange(len(chans))
        seqs[i] += 1
        # times mostly rising, sometimes earlier than the last one (a late message)
        t += rng.randrange(0, 5_000_000)
        log_t = max(0, t - (rng.randrange(0, 20_000_000) if rng.random() < 0.05 else 0))
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 300)))
        w.add_message(chans[i], log_t, data, log_t, seqs[i] & 0xFFFFFFFF)
        if flush_every and k % flush_every == flush_every - 1:
            w.flush()
    w.finish()
    return buf.getvalue()


#: without per-chunk message indexes (what the flight recorder once wrote: the Foxglove app
#: cannot read such a log, app.flightlog.writer); the same bytes either way
NO_MESSAGE_INDEXES = IndexType.ALL & ~IndexType.MESSAGE


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4])
@pytest.mark.parametrize("index_types", [IndexType.ALL, NO_MESSAGE_INDEXES])
@pytest.mark.parametrize("chunk_size,flush_every", [(512 * 1024, 125), (4096, None), (64, 7)])
def test_same_bytes_as_the_stock_writer(chunk_size, flush_every, index_types, compression):
    stock = _write(Writer, chunk_size, 3, flush_every, index_types, compression)
    fast = _write(FastWriter, chunk_size, 3, flush_every, index_types, compression)
    assert fast == stock
    # and it reads back: every message, in the indexed order
    msgs = list(make_reader(io.BytesIO(fast)).iter_messages())
    assert len(msgs) == 3000


def test_fast_path_is_taken():
    w = FastWriter(io.BytesIO(), chunk_size=1024, compression=CompressionType.LZ4)
    assert w._fast is not None  # the stock writer's private state was found (else the stock path runs)


def test_chunk_indexes_are_kept_as_their_bytes_until_the_summary():
    """The stock writer keeps a ChunkIndex object (and its dict of message index offsets) per
    chunk until finish; FastWriter keeps the record's bytes, which finish writes as they are."""
    import sys

    from mcap.records import ChunkIndex

    from app.flightlog.fast_mcap import _PackedChunkIndex

    buf = io.BytesIO()
    w = FastWriter(buf, chunk_size=1024, compression=CompressionType.ZSTD)
    w.start(profile="", library="slung test")
    sid = w.register_schema("s", "jsonschema", b"{}")
    chans = [w.register_channel(f"/c{i}", "json", sid) for i in range(11)]
    for k in range(4000):  # round robin: about 14 messages a chunk, most chunks with all 11 channels
        w.add_message(chans[k % 11], 1000 + k, b"x" * 40, 1000 + k, k)
    kept = list(w._Writer__chunk_indices)
    assert len(kept) > 100 and all(type(i) is _PackedChunkIndex for i in kept)
    assert max(sys.getsizeof(i) for i in kept) < 300  # 11 channels; the stock object and dict: about 1.2 kB
    w.finish()
    summary = make_reader(io.BytesIO(buf.getvalue())).get_summary()
    assert len(summary.chunk_indexes) == len(kept) + 1  # and the last chunk, written at finish
    assert all(isinstance(ci, ChunkIndex) and ci.message_index_offsets and ci.message_index_length > 0
               for ci in summary.chunk_indexes)
    msgs = list(make_reader(io.BytesIO(buf.getvalue())).iter_messages())
    assert [m.log_time for _, _, m in msgs] == [1000 + k for k in range(4000)]
