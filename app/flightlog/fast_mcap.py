"""The ``mcap`` package's :class:`mcap.writer.Writer` with a cheaper message path, same bytes.

The flight recorder adds about 1750 messages a second; the stock ``Writer.add_message`` builds a
``Message`` record object and writes it field by field (six ``struct.pack`` calls and a seek
back to patch the record length), which was two thirds of the writer thread's CPU (about
40 us per control tick of the flight app's ~60 us). :class:`FastWriter` packs a Message
record in one ``struct.pack`` and its chunk's message indexes (when written) in one each, and keeps the
statistics and chunk bookkeeping of the stock writer exactly, so the file is byte for byte
what ``Writer`` writes (``tests/test_flightlog_fast_mcap.py`` compares them).

The stock writer keeps every chunk's ChunkIndex record (with its dict of per-channel message
index offsets) in memory until :meth:`~mcap.writer.Writer.finish` writes the summary: about
1.2 kB a chunk with 11 channels. :class:`FastWriter` keeps each one as its record's bytes
instead (about 0.2 kB), written into the summary as they are: the same bytes, so a long log keeps
its per-chunk message indexes (which the Foxglove app's indexed reader needs: it refuses a
chunk index without them) at a fraction of the memory.

It reaches into the stock writer's private state (``mcap`` 1.x: ``Writer.__statistics``,
``Writer.__chunk_builder``, ``Writer.__chunk_size``, ``Writer.__finalize_chunk``,
``Writer.__chunk_indices``); when a version of ``mcap`` lacks any of it, :class:`FastWriter`
falls back to the stock methods.
"""

from __future__ import annotations

import struct

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import ChunkIndex, MessageIndex
from mcap.writer import IndexType, Writer

#: opcode, record length, then a Message's channel id, sequence, log time, publish time
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_OP_MESSAGE = int(Opcode.MESSAGE)
_OP_MESSAGE_INDEX = int(Opcode.MESSAGE_INDEX)
_INDEX_HEAD = struct.Struct("<BQHI")


class _PackedMessageIndex(MessageIndex):
    """A MessageIndex record written in one ``struct.pack`` (the bytes of ``MessageIndex.write``)."""

    def write(self, stream) -> None:
        recs = self.records
        n = len(recs)
        flat = [v for rec in recs for v in rec]
        stream.write(_INDEX_HEAD.pack(_OP_MESSAGE_INDEX, 2 + 4 + 16 * n, self.channel_id, 16 * n)
                     + struct.pack(f"<{2 * n}Q", *flat))


class _PackedChunkIndex(bytes):
    """A ChunkIndex record kept as its bytes (what ``ChunkIndex.write`` writes), written as they are."""

    __slots__ = ()

    @classmethod
    def of(cls, index: ChunkIndex) -> _PackedChunkIndex:
        rb = RecordBuilder()
        index.write(rb)
        return cls(rb.end())

    def write(self, stream) -> None:
        stream.write(self)


class _PackedChunkIndices(list):
    """The stock writer's list of chunk indexes (``Writer.__chunk_indices``), each kept packed
    as it is appended (the writer appends a chunk's index once complete, after its message
    indexes are written) and read back only by ``finish``, which calls ``write`` on each."""

    def append(self, index) -> None:
        super().append(_PackedChunkIndex.of(index) if isinstance(index, ChunkIndex) else index)


class FastWriter(Writer):
    """:class:`mcap.writer.Writer` (chunked) whose :meth:`add_message` costs a third (module docstring)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._index_messages = bool(kwargs.get("index_types", IndexType.ALL) & IndexType.MESSAGE)
        try:
            self._fast = (self._Writer__statistics, self._Writer__chunk_builder, int(self._Writer__chunk_size),
                          self._Writer__finalize_chunk)
            cb = self._fast[1]
            if cb is None or not all(hasattr(cb, a) for a in ("message_indices", "num_messages", "message_start_time",
                                                               "message_end_time", "record_writer")):
                self._fast = None  # not chunked, or another ChunkBuilder: the stock path
            elif not hasattr(cb.record_writer, "_buffer"):
                self._fast = None
        except (AttributeError, TypeError, ValueError):
            self._fast = None
        indices = getattr(self, "_Writer__chunk_indices", None)
        if type(indices) is list and not indices:
            self._Writer__chunk_indices = _PackedChunkIndices()

    def pending_messages(self) -> int:
        """Messages in the chunk being built (not in the stream yet; after a failed write of the
        chunk, those the stream never got: the stock writer resets its chunk only once written)."""
        cb = getattr(self, "_Writer__chunk_builder", None)
        return int(getattr(cb, "num_messages", 0) or 0)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0):
        fast = self._fast
        if fast is None:
            return super().add_message(channel_id, log_time, data, publish_time, sequence)
        st, cb, chunk_size, finalize = fast
        # the statistics, as Writer.add_message keeps them
        if st.message_count == 0:
            st.message_start_time = log_time
        elif log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        # the chunk, as ChunkBuilder.add_message keeps it
        if cb.num_messages == 0:
            cb.message_start_time = log_time
        elif log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        buf = cb.record_writer._buffer
        offset = buf.tell()
        if self._index_messages:  # kept per chunk only when written after it (IndexType.MESSAGE)
            index = cb.message_indices.get(channel_id)
            if index is None:
                index = cb.message_indices[channel_id] = _PackedMessageIndex(channel_id=channel_id, records=[])
            index.records.append((log_time, offset))
        cb.num_messages += 1
        buf.write(_MESSAGE_HEAD.pack(_OP_MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence, log_time,
                                     publish_time))
        buf.write(data)
        if offset + 9 + _MESSAGE_FIXED + len(data) > chunk_size:
            finalize()
