"""An append-only journal of serialized messages (the estimator's input, for a restart).

The estimator's working state (the rows of its window, or the per-aircraft sums of the
accumulating method) is a function of the messages it took, so a process restarted by the
supervisor rebuilds it by taking the same messages again: ``MessageJournal`` keeps them
next to the state file. Records are ``kind`` (one byte: the caller's code for the topic),
length (4 bytes, little endian) and the serialized bytes; ``append`` buffers, ``flush``
writes the buffer with one ``write`` to a file opened for appending (a process killed
between flushes loses only its buffer; a record cut short by a kill during the write is
ignored on reading). ``records()`` yields (kind, bytes) in order. ``reset()`` empties the
journal (a new run, as opposed to a restart); ``keep(records)`` rewrites it with only the
given records (atomically, temporary file + rename), for bounding its size.
"""
from __future__ import annotations

import os
import struct

_HEAD = struct.Struct("<BI")


class MessageJournal:
    def __init__(self, path: str):
        self.path = str(path)
        self._buffer = bytearray()
        self.bytes = os.path.getsize(self.path) if os.path.isfile(self.path) else 0
        self.records_appended = 0

    def append(self, kind: int, payload: bytes) -> None:
        self._buffer += _HEAD.pack(kind, len(payload))
        self._buffer += payload
        self.records_appended += 1

    def pending(self) -> int:
        return len(self._buffer)

    def flush(self) -> int:
        """Write the buffer; returns the bytes written."""
        if not self._buffer:
            return 0
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            data = bytes(self._buffer)
            view = memoryview(data)
            while view:
                n = os.write(fd, view)
                view = view[n:]
        finally:
            os.close(fd)
        self._buffer.clear()
        self.bytes += len(data)
        return len(data)

    def records(self):
        """(kind, payload) of every complete record on disk, in order."""
        if not os.path.isfile(self.path):
            return
        with open(self.path, "rb") as fh:
            data = fh.read()
        pos = 0
        while pos + _HEAD.size <= len(data):
            kind, n = _HEAD.unpack_from(data, pos)
            pos += _HEAD.size
            if pos + n > len(data):        # cut short by a kill during the write
                return
            yield kind, data[pos:pos + n]
            pos += n

    def reset(self) -> None:
        self._buffer.clear()
        if os.path.exists(self.path):
            os.unlink(self.path)
        self.bytes = 0

    def keep(self, records) -> None:
        """Rewrite the journal with ``records`` [(kind, payload)] only."""
        self.flush()
        tmp = self.path + ".tmp"
        with open(tmp, "wb") as fh:
            for kind, payload in records:
                fh.write(_HEAD.pack(kind, len(payload)))
                fh.write(payload)
        os.replace(tmp, self.path)
        self.bytes = os.path.getsize(self.path)
