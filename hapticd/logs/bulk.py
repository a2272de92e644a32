"""Many equal-length messages of one channel into an ``mcap`` Writer at numpy speed.

``mcap.writer.Writer.add_message`` costs ~3.4 µs a message in Python: at one
``/hapticd/state`` message per 10 ticks that was a third of an offline tick. The records
of equal-length messages have one layout (MCAP spec: opcode 0x05, length, channel id,
sequence, log time, publish time, data), so a block of them is built as one numpy
structured array and handed to the writer's open chunk in one write, with the chunk's
message index, time range and the file's statistics kept exactly as ``add_message``
keeps them (tests compare the two files through mcap's own reader).

That touches the writer's private state; when a version of ``mcap`` lays it out
otherwise, :func:`add_fixed_messages` falls back to ``add_message`` one by one. The
chunk's message index of the channel is kept as numpy blocks too (:class:`_BlockIndex`),
written as the same bytes ``MessageIndex.write`` writes.
"""

from __future__ import annotations

import numpy as np
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

__all__ = ["add_fixed_messages"]

_OP_MESSAGE = 0x05
_HEAD = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time


def _record_dtype(size: int) -> np.dtype:
    return np.dtype([("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
                     ("log_time", "<u8"), ("publish_time", "<u8"), ("data", "u1", (size,))])


class _BlockIndex(MessageIndex):
    """A chunk's message index of one channel, kept as numpy blocks of (log time, offset)
    pairs and written in one go: the same record ``MessageIndex.write`` makes from its
    list of tuples (which costs two Python calls a message). Pairs that ``add_message``
    put in ``records`` meanwhile are merged in, in offset order."""

    def __init__(self, channel_id: int):
        super().__init__(channel_id=channel_id, records=[])
        self.blocks: list[np.ndarray] = []

    def write(self, stream) -> None:
        pairs = self.blocks + ([np.array(self.records, "<u8")] if self.records else [])
        table = np.concatenate(pairs) if pairs else np.empty((0, 2), "<u8")
        if self.records and self.blocks:
            table = table[np.argsort(table[:, 1], kind="stable")]
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(table) * 16)
        stream.write(table.astype("<u8", copy=False).tobytes())
        stream.finish_record()


def _internals(writer: Writer):
    builder = getattr(writer, "_Writer__chunk_builder", None)
    stats = getattr(writer, "_Writer__statistics", None)
    finalize = getattr(writer, "_Writer__maybe_finalize_chunk", None)
    if builder is None or stats is None or finalize is None or \
            not hasattr(builder, "record_writer") or not hasattr(builder, "message_indices"):
        return None
    return builder, stats, finalize


def add_fixed_messages(writer: Writer, channel_id: int, log_times: np.ndarray, data: bytes,
                       size: int, first_sequence: int) -> None:
    """Add ``len(log_times)`` messages of ``size`` bytes each (``data``, back to back) on
    ``channel_id``, log time = publish time, sequence numbers from ``first_sequence``."""
    n = len(log_times)
    if not n:
        return
    internals = _internals(writer)
    if internals is None:
        for k, t in enumerate(log_times.tolist()):
            writer.add_message(channel_id, t, data[k * size:(k + 1) * size], t,
                               first_sequence + k)
        return
    builder, stats, finalize = internals
    recs = np.empty(n, _record_dtype(size))
    recs["op"] = _OP_MESSAGE
    recs["length"] = _HEAD + size
    recs["channel"] = channel_id
    recs["sequence"] = (first_sequence + np.arange(n)) & 0xFFFFFFFF
    recs["log_time"] = log_times
    recs["publish_time"] = log_times
    recs["data"] = np.frombuffer(data, np.uint8).reshape(n, size)
    t_min, t_max = int(log_times.min()), int(log_times.max())
    # the chunk: its message index, time range and count, as ChunkBuilder.add_message
    start = builder.record_writer.count
    offsets = start + np.arange(n, dtype=np.uint64) * recs.itemsize
    if builder.num_messages == 0:
        builder.message_start_time = t_min
    else:
        builder.message_start_time = min(builder.message_start_time, t_min)
    builder.message_end_time = max(builder.message_end_time, t_max)
    index = builder.message_indices.get(channel_id)
    if not isinstance(index, _BlockIndex):
        block = _BlockIndex(channel_id)
        if index is not None:
            block.records = index.records  # add_message's, from earlier in the chunk
        index = builder.message_indices[channel_id] = block
    index.blocks.append(np.column_stack([log_times.astype(np.uint64), offsets]))
    builder.num_messages += n
    builder.record_writer.write(recs.tobytes())
    # the file's statistics, as Writer.add_message
    if stats.message_count == 0:
        stats.message_start_time = t_min
    else:
        stats.message_start_time = min(t_min, stats.message_start_time)
    stats.message_end_time = max(t_max, stats.message_end_time)
    stats.channel_message_counts[channel_id] += n
    stats.message_count += n
    finalize()
