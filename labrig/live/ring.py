"""The ring the loop hands its rows to: preallocated float64 columns and a header of counts.

One buffer: the header (:class:`RingHeader`, 8 int64 slots) then ``len(keys)`` columns of
``capacity`` rows. In the thread mode it is a bytearray; for a streaming process it is shared
memory, written by the loop and read by the child (one writer per field: the loop puts rows and
asks to stop, the streamer takes, sends and reports the sink's state). A full ring overwrites its
oldest rows: those are dropped for the viewer only, and counted.
"""

from __future__ import annotations

import ctypes
import enum

import numpy as np


class SinkState(enum.IntEnum):
    """The sink's state as the streamer reports it in the header."""

    STARTING = 0
    LIVE = 1
    OFF = -1               # off after a problem: rows are taken and discarded


class RingHeader(ctypes.Structure):
    """The header's named int64 fields, in place over the buffer (a field set is one store)."""

    _fields_ = [
        ("written", ctypes.c_int64),     # rows put (stored after the row: a reader sees it whole)
        ("read", ctypes.c_int64),        # the next row to take
        ("taken", ctypes.c_int64),       # rows taken
        ("stop", ctypes.c_int64),        # 1: the streamer is asked to finish
        ("state", ctypes.c_int64),       # SinkState
        ("sent", ctypes.c_int64),        # rows sent to the sink
        ("_spare", ctypes.c_int64 * 2),
    ]


HEADER_BYTES = ctypes.sizeof(RingHeader)


class Ring:
    """``capacity`` rows of the columns ``keys`` (``columns[j]`` is key j's) and their header."""

    def __init__(self, buf, keys: list[str], capacity: int, shm=None) -> None:
        self.keys = list(keys)
        self.capacity = int(capacity)
        self._shm = shm
        self.header = RingHeader.from_buffer(buf)
        self.columns = np.ndarray((len(self.keys), self.capacity), dtype=np.float64, buffer=buf,
                                  offset=HEADER_BYTES)

    @staticmethod
    def nbytes(n_keys: int, capacity: int) -> int:
        return HEADER_BYTES + n_keys * capacity * 8

    @classmethod
    def in_memory(cls, keys: list[str], capacity: int) -> Ring:
        """A ring in this process's memory (the thread mode)."""
        return cls(bytearray(cls.nbytes(len(keys), capacity)), keys, capacity)

    @classmethod
    def shared(cls, keys: list[str], capacity: int) -> Ring:
        """A ring in new shared memory, its header zeroed (another process attaches by
        :attr:`name`)."""
        from multiprocessing import shared_memory

        shm = shared_memory.SharedMemory(create=True, size=cls.nbytes(len(keys), capacity))
        ring = cls(shm.buf, keys, capacity, shm)
        ctypes.memset(ctypes.addressof(ring.header), 0, HEADER_BYTES)
        return ring

    @classmethod
    def attach(cls, name: str, keys: list[str], capacity: int) -> Ring:
        """The shared ring another process created (:meth:`shared`)."""
        from multiprocessing import shared_memory

        shm = shared_memory.SharedMemory(name=name)
        return cls(shm.buf, keys, capacity, shm)

    @property
    def name(self) -> str:
        return self._shm.name

    def take(self, newest: bool) -> dict[str, np.ndarray] | None:
        """Every row put since the last take, as columns (a slice copy per column), oldest first;
        rows overwritten before they were taken are skipped (dropped). ``newest=False`` leaves the
        newest row for the next take (read by another process, it may be mid-write)."""
        hdr, ring, cap = self.header, self.columns, self.capacity
        w, r = hdr.written, hdr.read
        if not newest:
            w -= 1
        if w - r > cap:
            r = w - cap
        n = w - r
        if n <= 0:
            return None
        hdr.read = w
        hdr.taken += n
        a = r % cap
        if a + n <= cap:
            return {k: ring[j, a:a + n].copy() for j, k in enumerate(self.keys)}
        return {k: np.concatenate((ring[j, a:], ring[j, :a + n - cap]))
                for j, k in enumerate(self.keys)}

    def dropped(self, closed: bool) -> int:
        """Rows overwritten before they were taken, or (``closed``) never taken."""
        hdr = self.header
        w, r, taken = hdr.written, hdr.read, hdr.taken
        pending = min(max(w - r, 0), self.capacity) if not closed else 0
        return max(0, w - taken - pending)

    def close(self, unlink: bool = False) -> None:
        """Let go of the buffer (and ``unlink``: remove the shared memory). The header is kept as
        a copy, so its counts stay readable; views of the columns held elsewhere must be gone
        first (or the memory is unmapped only when they are collected)."""
        self.header = RingHeader.from_buffer_copy(self.header)
        self.columns = np.zeros((len(self.keys), 0))
        shm, self._shm = self._shm, None
        if shm is None:
            return
        if unlink:
            try:
                shm.unlink()
            except OSError:
                pass
        try:
            shm.close()
        except (OSError, BufferError):           # a view still alive: unmapped when collected
            pass
