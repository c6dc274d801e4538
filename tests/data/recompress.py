"""Rewrite an MCAP flight log with zstd chunks at level 19 (the same schemas, channels,
messages and metadata records, lossless) to keep a committed test log small:

    python tests/data/recompress.py IN.mcap OUT.mcap
"""

import sys
import types

import mcap.writer
import zstandard
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

# the mcap writer compresses at zstd's default level; this data is written once: level 19
_ZSTD = zstandard.ZstdCompressor(level=19)
mcap.writer.zstandard = types.SimpleNamespace(compress=_ZSTD.compress)


def recompress(src: str, dst: str) -> None:
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        reader = make_reader(fi)
        header = reader.get_header()
        w = Writer(fo, compression=CompressionType.ZSTD, chunk_size=8 * 1024 * 1024)
        w.start(profile=header.profile, library=header.library)
        schemas, channels = {}, {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas.get(channel.schema_id, 0), channel.metadata)
            w.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        fi.seek(0)
        for md in make_reader(fi).iter_metadata():
            w.add_metadata(md.name, md.metadata)
        w.finish()


if __name__ == "__main__":
    recompress(sys.argv[1], sys.argv[2])
