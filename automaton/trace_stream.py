"""Traces that stream to disk: an ``.npz`` written in chunks as a run goes, and read back
lazily.

A long run's trace need not sit in memory. With ``Master(..., stream_to=path)`` the master
records into a buffer of a few samples (``stream_chunk``) and appends each full buffer to
``path``, an uncompressed ``.npz`` whose members (one ``.npy`` per signal, as
:func:`numpy.savez` writes them) are laid out for the whole run before it starts: every
member's first axis is the sample axis, so each chunk is one contiguous write per member.
The file is an ordinary zip (ZIP64, stored, CRC-32 per member) that :func:`numpy.load` and
:meth:`Trace.load_npz <automaton.trace.Trace.load_npz>` read like any other; the
directory is written when the run ends (a run that ends early shrinks its members in
place: their unused tails stay holes of a sparse file).

The trace the run returns holds :class:`StoredArray` signals: read-only arrays that read
what they are indexed with from the file (``X[:, 3:7, :3]`` copies those values only),
through a memory map whose pages are released after each piece, so the process's
resident memory does not grow with the file. Anything numpy does with them works
(``np.asarray``, ufuncs, operators): what needs the whole array reads it whole.
:meth:`Trace.save_npz <automaton.trace.Trace.save_npz>` to the file a trace streams into
amends it in place (its new signals and header appended, the directory rewritten); to
another path it copies piece by piece. ``Trace.load_npz(path, lazy=True)`` opens any
uncompressed ``.npz`` this way.

Only numeric signals stream (a String/Binary port's objects do not: the master refuses
them with ``stream_to``).
"""

from __future__ import annotations

import io
import mmap
import os
import struct
import threading
import weakref
import zipfile
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.lib import format as npformat
from numpy.lib.mixins import NDArrayOperatorsMixin

from .exceptions import ParameterError

if TYPE_CHECKING:
    from .trace import Trace

__all__ = ["NpzStore", "StoredArray", "is_stored", "release", "save_stored_npz"]

#: The span of rows a read copies out of the map at a time (and the size of the pieces a
#: copy or an amend writes).
PIECE_BYTES = 16 * 2**20
# Pages are released after every piece: the kernel maps some 16 pages around each page a
# read faults in, so a strided read (``X[:, b, :3]``: a few agents of every sample) maps
# nearly its whole span; keeping pages between reads would keep the whole file.
_ALIGN = 64  # member data starts on a 64-byte boundary (numpy's own alignment)
_PAD_ID = 0xD935  # the extra field id zip aligners use for padding
_DOS_TIME = (0, 0x21)  # 1980-01-01 00:00: no clock in the file, so two runs give equal bytes


def _npy_header(shape: tuple[int, ...], dtype: np.dtype) -> bytes:
    buf = io.BytesIO()
    npformat.write_array_header_1_0(buf, {"descr": npformat.dtype_to_descr(dtype),
                                          "fortran_order": False, "shape": tuple(shape)})
    return buf.getvalue()


def _local_header(name: bytes, size: int, crc: int, pad: int) -> bytes:
    extra = struct.pack("<HHQQ", 1, 16, size, size)
    if pad:
        extra += struct.pack("<HH", _PAD_ID, pad - 4) + b"\0" * (pad - 4)
    return struct.pack("<IHHHHHIIIHH", 0x04034B50, 45, 0, 0, *_DOS_TIME, crc,
                       0xFFFFFFFF, 0xFFFFFFFF, len(name), len(extra)) + name + extra


def _local_size(name: bytes, at: int) -> tuple[int, int]:
    """The local header's length at offset ``at`` and its padding, so that the member's
    ``.npy`` header (128 bytes or a multiple of 64) ends, and its data starts, aligned."""
    base = 30 + len(name) + 20
    pad = (-(at + base)) % _ALIGN
    if pad and pad < 4:  # a padding field needs 4 bytes of its own
        pad += _ALIGN
    return base + pad, pad


class _Member:
    """One ``.npy`` member: where its local header, ``.npy`` header and data are, its
    shape (rows = its first axis), its dtype, and its CRC-32 when it is known."""

    __slots__ = ("name", "at", "data", "shape", "dtype", "crc", "crc_rows", "reserved")

    def __init__(self, name: str, at: int, data: int, shape, dtype, crc: int,
                 crc_rows: int, reserved: int):
        self.name, self.at, self.data = name, at, data
        self.shape, self.dtype = tuple(int(s) for s in shape), np.dtype(dtype)
        # the CRC-32 of the .npy header and of the first crc_rows rows of data (for the
        # whole member once crc_rows is its row count)
        self.crc, self.crc_rows = crc, crc_rows
        self.reserved = reserved  # the rows the file has room for

    @property
    def row_bytes(self) -> int:
        return int(np.prod(self.shape[1:], dtype=np.int64)) * self.dtype.itemsize

    @property
    def nbytes(self) -> int:
        return (self.shape[0] if self.shape else 1) * self.row_bytes if self.shape \
            else self.dtype.itemsize

    @property
    def header(self) -> bytes:
        return _npy_header(self.shape, self.dtype)

    @property
    def end(self) -> int:
        rows = self.reserved if self.shape else 1
        return self.data + rows * self.row_bytes if self.shape else self.data + self.nbytes


#: One store per file in this process, so that every array of a trace that reopens it
#: (unpickled, say) shares it, and an amend sees them all as its own.
_STORES: weakref.WeakValueDictionary[str, NpzStore] = weakref.WeakValueDictionary()
_STORES_LOCK = threading.Lock()


class NpzStore:
    """An uncompressed ``.npz`` file whose members are mapped for reading and can be
    written in row chunks, extended with new members and given a new directory.

    Made by :meth:`create` (a file laid out for a run, written by :meth:`append`) or
    :meth:`open` (an existing uncompressed ``.npz``, for lazy reading).
    """

    def __init__(self, path: Path, members: dict[str, _Member], end: int, writable: bool):
        self.path = path
        self.members = members
        #: the members laid out for a run (:meth:`create`), which :meth:`append` writes:
        #: a member :meth:`finish` appends under the same name replaces one of them in
        #: the directory only
        self.layout = dict(members)
        self.end = end  # where the next member (or the directory) goes
        self.writable = writable
        self._fd: int | None = None
        self._map: mmap.mmap | None = None
        self._mapped = 0
        self._lock = threading.Lock()
        self.rows = 0  # rows appended so far (a store being written)
        #: a write in the background (:meth:`append` with ``background``): its thread, the
        #: copies it writes from, and what it raised
        self._writer: threading.Thread | None = None
        self._spare: dict[str, np.ndarray] = {}
        self._failed: BaseException | None = None
        self._writing = threading.Lock()  # (the writer thread's handle)
        self._write_lock = threading.Lock()  # one write at a time: the CRC runs in order
        #: the jumps of the header last written and their JSON (:func:`_header_text`)
        self._jumps_json: tuple[list, str] | None = None
        #: where the last :meth:`finish` began to append, and the members it appended there
        self._tail: tuple[int, set[str]] | None = None

    # -- making -------------------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | Path, members: dict[str, tuple[tuple[int, ...], Any]],
               rows: int) -> NpzStore:
        """Lay out ``path`` for ``rows`` rows of each member (name -> (row shape, dtype)):
        every local and ``.npy`` header written, the data left as holes."""
        path = Path(path)
        if not path.name.endswith(".npz"):
            path = path.with_name(path.name + ".npz")
        table: dict[str, _Member] = {}
        at = 0
        # a new file, not the old one truncated: arrays still mapping an earlier run's
        # file keep reading it
        path.unlink(missing_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            for name, (row, dtype) in members.items():
                dtype = np.dtype(dtype)
                if dtype.hasobject:
                    raise ParameterError(f"`stream_to`: signal {name!r} holds Python "
                                         f"objects (a String or Binary port), which cannot "
                                         f"stream; record it without stream_to.")
                m = _Member(name, at, 0, (rows, *row), dtype, 0, 0, rows)
                key = f"{name}.npy".encode()
                size, pad = _local_size(key, at)
                head = m.header
                m.data = at + size + len(head)
                m.crc = zlib.crc32(head)  # of the header: the rows follow as they come
                os.pwrite(fd, _local_header(key, len(head) + m.nbytes, 0, pad) + head, at)
                table[name] = m
                at = m.end
            os.ftruncate(fd, at)
        except BaseException:
            os.close(fd)
            path.unlink(missing_ok=True)
            raise
        store = cls(path, table, at, True)
        store._fd = fd
        with _STORES_LOCK:
            _STORES[str(path.resolve())] = store
        return store

    @classmethod
    def open(cls, path: str | Path) -> NpzStore | None:
        """The store of the uncompressed ``.npz`` at ``path`` (shared by every caller in
        this process), or None if a member is compressed, Fortran-ordered or of objects
        (such a file loads whole)."""
        path = Path(path)
        key = str(path.resolve())
        with _STORES_LOCK:
            known = _STORES.get(key)
            if known is not None:
                return known
        members: dict[str, _Member] = {}
        end = 0
        with zipfile.ZipFile(path) as z, open(path, "rb") as fh:
            for info in z.infolist():
                if info.compress_type != zipfile.ZIP_STORED or not info.filename.endswith(
                        ".npy"):
                    return None
                fh.seek(info.header_offset)
                local = fh.read(30)
                n, e = struct.unpack("<HH", local[26:30])
                at_npy = info.header_offset + 30 + n + e
                fh.seek(at_npy)
                version = npformat.read_magic(fh)
                if version not in ((1, 0), (2, 0)):
                    return None
                shape, fortran, dtype = (npformat.read_array_header_1_0 if version == (1, 0)
                                         else npformat.read_array_header_2_0)(fh)
                if fortran or dtype.hasobject:
                    return None
                rows = shape[0] if shape else 1
                m = _Member(info.filename[:-4], info.header_offset, fh.tell(), shape, dtype,
                            info.CRC, rows, rows)
                members[m.name] = m
                end = max(end, info.header_offset + 30 + n + e + info.file_size)
        store = cls(path, members, end, False)
        with _STORES_LOCK:
            _STORES[key] = _STORES.get(key) or store
            return _STORES[key]

    # -- writing a run ------------------------------------------------------------------------
    def append(self, chunk: dict[str, np.ndarray], n: int, background: bool = False) -> None:
        """Write the first ``n`` rows of each member's buffer (name -> array) after the
        rows written so far. ``background``: from a copy of them, in a thread, so that
        the caller fills its buffers again while they are written and their CRC computed
        (both release the GIL: on a second core, the run does not wait for its disk);
        every other method waits for that write first."""
        if not background:
            self.write_rows(chunk, n, self.rows)
            self.rows += n
            return
        self.wait()
        spare = self._spare
        for name, buf in chunk.items():
            if name not in spare or spare[name].shape != buf.shape or \
                    spare[name].dtype != buf.dtype:
                spare[name] = np.empty_like(buf)
            np.copyto(spare[name][:n], buf[:n])
        copies = {name: spare[name] for name in chunk}
        row = self.rows
        self.rows += n

        def write() -> None:
            try:
                with self._write_lock:
                    self._write(copies, n, row)
            except BaseException as e:  # noqa: BLE001 - raised by the next wait()
                self._failed = e

        with self._writing:
            self._writer = threading.Thread(target=write, daemon=True,
                                            name=f"hycosim-stream-{self.path.name}")
            self._writer.start()

    def wait(self) -> None:
        """Wait for a write in the background (:meth:`append`); raise what it raised."""
        with self._writing:
            writer, self._writer = self._writer, None
            if writer is not None:
                writer.join()
            failed, self._failed = self._failed, None
        if failed is not None:
            raise failed

    def write_rows(self, chunk: dict[str, np.ndarray], n: int, row: int) -> None:
        """Write the first ``n`` rows of each buffer as rows ``row ..`` of its member (the
        running CRC follows where they continue it; :meth:`finish` reads the rest)."""
        self.wait()
        with self._write_lock:
            self._write(chunk, n, row)

    def _write(self, chunk: dict[str, np.ndarray], n: int, row: int) -> None:
        fd = self._fd
        if fd is None:
            raise ParameterError(f"`{self.path}` is not open for writing.")
        for name, buf in chunk.items():
            m = self.layout[name]
            if row + n > m.reserved:
                raise ParameterError(f"`{self.path}`: member {name!r} has room for "
                                     f"{m.reserved} rows; got rows {row}..{row + n - 1}.")
            data = _bytes(buf[:n])
            os.pwrite(fd, data, m.data + row * m.row_bytes)
            if m.crc_rows == row:
                m.crc = zlib.crc32(data, m.crc)
                m.crc_rows = row + n

    def stored(self, name: str, rows: int | None = None) -> StoredArray:
        """Member ``name`` as a lazy array of its first ``rows`` rows (default all)."""
        m = self.members[name]
        rows = m.shape[0] if rows is None else rows
        return StoredArray(self, name, (rows, *m.shape[1:]) if m.shape else (), m.dtype)

    # -- reading ------------------------------------------------------------------------------
    def view(self, name: str, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
        """Member ``name``'s data mapped (no copy: the caller copies and releases)."""
        m = self.members[name]
        need = m.data + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if self._writer is not None:
            self.wait()
        with self._lock:
            if self._map is None or self._mapped < need:
                self._remap()
            assert self._map is not None
            return np.ndarray(shape, dtype, buffer=self._map, offset=m.data)

    def _remap(self) -> None:
        if self._map is not None:
            try:
                self._map.close()
            except BufferError:  # a view still lives: leave it mapped, map anew
                pass
        with open(self.path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            self._map = mmap.mmap(fh.fileno(), size, access=mmap.ACCESS_READ)
        self._mapped = size
        if hasattr(self._map, "madvise") and hasattr(mmap, "MADV_RANDOM"):
            self._map.madvise(mmap.MADV_RANDOM)  # no read-ahead: the reads are strided

    def release(self, start: int, stop: int) -> None:
        """Drop the map's pages in bytes [start, stop) from this process's resident set
        (the file's pages stay in the page cache)."""
        mp = self._map
        if mp is None or not hasattr(mp, "madvise") or not hasattr(mmap, "MADV_DONTNEED"):
            return
        lo = start - start % mmap.PAGESIZE
        hi = min(stop, self._mapped)
        if hi > lo:
            mp.madvise(mmap.MADV_DONTNEED, lo, hi - lo)

    def close(self) -> None:
        """Close the file and the map (the arrays reopen them when read again)."""
        self.wait()
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        with self._lock:
            if self._map is not None:
                try:
                    self._map.close()
                except BufferError:
                    pass
                self._map, self._mapped = None, 0

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - at interpreter exit
            pass

    # -- the directory ------------------------------------------------------------------------
    def finish(self, entries: dict[str, Any]) -> Path:
        """Make the file the ``.npz`` of ``entries`` (name -> array or StoredArray), in
        that order: a StoredArray of one of this store's members under the same name is
        kept where it is (shrunk in place when it holds fewer rows), anything else is
        appended; then the directory. Members not named are left out of it."""
        self.wait()
        fd = self._fd if self._fd is not None else os.open(self.path, os.O_RDWR)
        try:
            keep: list[_Member] = []
            new: list[tuple[str, Any]] = []
            for name, value in entries.items():
                m = self.members.get(name)
                if isinstance(value, StoredArray) and value.store is self and \
                        value.name == name and m is not None and value.dtype == m.dtype \
                        and value._raw == m.dtype and len(value.shape) == len(m.shape) and \
                        value.shape[1:] == m.shape[1:] and \
                        (value.shape[0] if value.shape else 1) <= m.reserved:
                    self._settle(fd, m, value.shape[0] if value.shape else 1)
                    keep.append(m)
                else:
                    new.append((name, value))
            at = max([self.end, *(m.end for m in self.members.values())])
            last = self._tail
            if last is not None and last[1] == {"__trace__"} and \
                    "__trace__" in dict(new) and \
                    all(m.at < last[0] for m in self.members.values()
                        if m.name != "__trace__"):
                # the header the last finish appended, last in the file, is replaced: its
                # room is reused (a header is read whole, never kept as a stored array)
                del self.members["__trace__"]
                at = last[0]
            self._tail = (at, {name for name, _ in new})
            for name, value in new:
                m = self._write_member(fd, name, value, at)
                self.members[name] = m
                keep.append(m)
                at = m.end
            order = {n: i for i, n in enumerate(entries)}
            keep.sort(key=lambda m: order[m.name])
            self.end = at
            directory = b"".join(self._central(m) for m in keep)
            end64 = at + len(directory)
            tail = struct.pack("<IQHHIIQQQQ", 0x06064B50, 44, 45, 45, 0, 0, len(keep),
                               len(keep), len(directory), at)
            tail += struct.pack("<IIQI", 0x07064B50, 0, end64, 1)
            tail += struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, 0xFFFF, 0xFFFF, 0xFFFFFFFF,
                                0xFFFFFFFF, 0)
            os.pwrite(fd, directory + tail, at)
            os.ftruncate(fd, end64 + len(tail))
        finally:
            if fd is not self._fd:
                os.close(fd)
        return self.path

    def _central(self, m: _Member) -> bytes:
        key = f"{m.name}.npy".encode()
        size = len(m.header) + m.nbytes
        extra = struct.pack("<HHQQQ", 1, 24, size, size, m.at)
        return struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 45 | (3 << 8), 45, 0, 0,
                           *_DOS_TIME, m.crc, 0xFFFFFFFF, 0xFFFFFFFF, len(key),
                           len(extra), 0, 0, 0, 0o100644 << 16, 0xFFFFFFFF) + key + extra

    def _settle(self, fd: int, m: _Member, rows: int) -> None:
        """Member ``m`` as its first ``rows`` rows: its CRC read anew unless the running
        one covers them, its headers rewritten in place (numpy's ``.npy`` header keeps
        its length when the first axis changes)."""
        if m.shape and rows != m.shape[0] or m.crc_rows != rows:
            old = m.header
            if m.shape:
                m.shape = (rows, *m.shape[1:])
            head = m.header
            if len(head) != len(old):  # cannot happen with numpy's growth padding
                raise ParameterError(f"`{self.path}`: member {m.name!r} cannot shrink in "
                                     f"place.")
            crc = zlib.crc32(head)
            done, total = 0, m.nbytes
            while done < total:
                piece = os.pread(fd, min(PIECE_BYTES, total - done), m.data + done)
                if not piece:
                    raise ParameterError(f"`{self.path}` is shorter than its member "
                                         f"{m.name!r}.")
                crc = zlib.crc32(piece, crc)
                done += len(piece)
            m.crc, m.crc_rows = crc, rows
        head, total, crc = m.header, m.nbytes, m.crc
        key = f"{m.name}.npy".encode()
        size, pad = _local_size(key, m.at)
        os.pwrite(fd, _local_header(key, len(head) + total, crc, pad) + head, m.at)

    def _write_member(self, fd: int, name: str, value, at: int) -> _Member:
        """Append member ``name`` (an array, or a StoredArray copied piece by piece)."""
        arr = value if isinstance(value, StoredArray) else np.asarray(value)
        if arr.dtype.hasobject:
            raise ParameterError(f"signal {name!r} holds Python objects (a String or Binary "
                                 f"port); a streamed trace cannot store it.")
        shape = tuple(arr.shape)
        rows = shape[0] if shape else 1
        m = _Member(name, at, 0, shape, arr.dtype, 0, rows, rows)
        key = f"{name}.npy".encode()
        size, pad = _local_size(key, at)
        head = m.header
        m.data = at + size + len(head)
        crc = zlib.crc32(head)
        pos = m.data
        for piece in _pieces(arr):
            data = _bytes(piece)
            os.pwrite(fd, data, pos)
            crc = zlib.crc32(data, crc)
            pos += len(data)
        m.crc = crc
        os.pwrite(fd, _local_header(key, len(head) + m.nbytes, crc, pad) + head, at)
        return m


def _bytes(a) -> memoryview:
    """The bytes of array ``a`` in C order (a view where it is contiguous)."""
    return np.ascontiguousarray(a).reshape(-1).view(np.uint8).data


def _pieces(arr):
    """``arr`` in pieces of about :data:`PIECE_BYTES` along its first axis."""
    if arr.ndim == 0:
        yield np.asarray(arr)
        return
    rows = max(1, PIECE_BYTES // max(1, arr.nbytes // max(1, arr.shape[0])))
    for i in range(0, arr.shape[0], rows):
        yield np.asarray(arr[i:i + rows])
    if arr.shape[0] == 0:
        yield np.asarray(arr)


def _result(view: np.ndarray, rest: tuple, shape: tuple[int, ...], dtype) -> np.ndarray:
    """An empty result of ``shape`` laid out in memory as numpy lays out the copy that
    ``view[:, *rest]`` makes (an advanced index's axes outermost), so that reductions
    over it sum in numpy's order: the layout read off the same index on two rows."""
    probe = np.broadcast_to(np.zeros((), view.dtype), (2, *view.shape[1:]))[
        (slice(None), *rest)]
    if probe.ndim != len(shape) or any(st == 0 for st, n in zip(probe.strides, probe.shape,
                                                                 strict=True) if n > 1):
        return np.empty(shape, dtype)  # a basic index: numpy's result is a view
    order = sorted(range(probe.ndim), key=lambda a: -abs(probe.strides[a]))
    return np.empty([shape[a] for a in order], dtype).transpose(np.argsort(order))


def _advanced(ix) -> bool:
    return isinstance(ix, (list, np.ndarray, bool, np.bool_)) and \
        not (isinstance(ix, np.ndarray) and ix.ndim == 0 and ix.dtype.kind in "iu")


class StoredArray(NDArrayOperatorsMixin):
    """A read-only array kept in a file (a member of an :class:`NpzStore`).

    Indexing copies what it selects, piece by piece along the first axis, releasing the
    mapped pages after each piece; ``np.asarray`` reads it whole. It has an array's
    ``shape``, ``dtype``, ``ndim``, ``size``, ``nbytes`` and ``len``; numpy's functions,
    ufuncs and operators take it (reading it whole), and so does any other attribute of an
    array (``a.max()``): only indexing reads a part.
    """

    __array_priority__ = 10.0

    def __init__(self, store: NpzStore, name: str, shape: tuple[int, ...], dtype,
                 as_dtype=None):
        self.store, self.name = store, name
        self.shape = tuple(int(s) for s in shape)
        self._raw = np.dtype(dtype)
        self.dtype = np.dtype(as_dtype) if as_dtype is not None else self._raw

    # the array's attributes
    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    @property
    def nbytes(self) -> int:
        return self.size * self.dtype.itemsize

    def __len__(self) -> int:
        if not self.shape:
            raise TypeError("len() of a 0-d stored array")
        return self.shape[0]

    def __repr__(self) -> str:
        return (f"StoredArray(shape={self.shape}, dtype={self.dtype}, member={self.name!r} "
                f"of {str(self.store.path)!r})")

    def __reduce__(self):
        return (_reopen, (str(self.store.path), self.name, self.shape, self._raw.str,
                          self.dtype.str))

    def head(self, rows: int) -> StoredArray:
        """The first ``rows`` rows, still in the file."""
        return StoredArray(self.store, self.name, (min(rows, self.shape[0]), *self.shape[1:]),
                           self._raw, self.dtype)

    def astype(self, dtype, copy: bool = True):
        """A stored array that reads as ``dtype`` (no data is read here)."""
        return StoredArray(self.store, self.name, self.shape, self._raw, dtype)

    # reading
    def __getitem__(self, index) -> np.ndarray:
        view = self.store.view(self.name, self.shape, self._raw)
        m = self.store.members[self.name]
        try:
            return self._read(view, index, m.data)
        finally:
            del view

    def _read(self, view: np.ndarray, index, base: int) -> np.ndarray:
        # ``base``: where the member's data starts in the file
        idx = index if isinstance(index, tuple) else (index,)
        if idx and idx[0] is Ellipsis and len(idx) <= self.ndim:
            idx = (slice(None), *idx)
        first, rest = (idx[0], idx[1:]) if idx else (slice(None), ())
        adv = [i for i, ix in enumerate(rest) if _advanced(ix)]
        row = view.strides[0] if view.ndim else 0
        if not isinstance(first, slice) or not self.shape or \
                (adv and adv != list(range(adv[0], adv[-1] + 1))):
            few = np.array(view[index], dtype=self.dtype)  # a few rows, or numpy's own order
            self.store.release(base, base + view.nbytes)
            return few
        rows = range(*first.indices(self.shape[0]))
        step = max(1, abs(rows.step))
        per = max(1, PIECE_BYTES // max(1, row * step))
        out: np.ndarray | None = None
        for k in range(0, len(rows), per):
            sub = rows[k:k + per]
            piece = view[(slice(sub.start, sub.stop if sub.stop >= 0 else None, sub.step),
                          *rest)]
            if out is None:
                out = _result(view, rest, (len(rows), *piece.shape[1:]), self.dtype)
            out[k:k + len(sub)] = piece
            lo, hi = sorted((sub[0], sub[-1]))
            self.store.release(base + lo * row, base + (hi + 1) * row)
        if out is None:  # no rows
            out = np.array(view[(first, *rest)], dtype=self.dtype)
        return out

    def __array__(self, dtype=None, copy=None):
        out = self[...]
        return out if dtype is None else out.astype(dtype, copy=False)

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        inputs = tuple(np.asarray(x) if isinstance(x, StoredArray) else x for x in inputs)
        if "out" in kwargs:
            kwargs["out"] = tuple(np.asarray(x) if isinstance(x, StoredArray) else x
                                  for x in kwargs["out"])
        return getattr(ufunc, method)(*inputs, **kwargs)

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def copy(self) -> np.ndarray:
        return np.asarray(self)

    def __getattr__(self, name: str):
        # any other array attribute or method (reshape, max, tolist, T, ...) on the whole
        if name.startswith("_") or not hasattr(np.ndarray, name):
            raise AttributeError(name)
        return getattr(np.asarray(self), name)


def _reopen(path: str, name: str, shape, raw: str, dtype: str) -> StoredArray:
    store = NpzStore.open(path)
    if store is None or name not in store.members:
        raise ParameterError(f"`{path}` no longer holds the stored signal {name!r}.")
    return StoredArray(store, name, tuple(shape), np.dtype(raw), np.dtype(dtype))


def is_stored(trace: Trace) -> bool:
    """Whether any array of ``trace`` is kept in a file (a :class:`StoredArray`)."""
    return any(isinstance(v, StoredArray) for d in (trace.signals, trace.modes,
                                                    trace.jump_counts) for v in d.values()) \
        or isinstance(trace.t, StoredArray)


def release(trace: Trace) -> None:
    """Close the files and maps of ``trace``'s stored arrays (so that the files can be
    moved, on every OS); reading one afterwards opens its file again by its path."""
    for d in (trace.signals, trace.modes, trace.jump_counts):
        for v in d.values():
            if isinstance(v, StoredArray):
                v.store.close()


#: Stands for the jumps in a header encoded without them (:func:`_header_text`).
_JUMPS_MARK = "\x00hycosim: the jumps\x00"


def _header_text(trace: Trace, store: NpzStore | None = None) -> str:
    """``json.dumps(trace._header())`` (what :func:`automaton.trace_formats.save_npz`
    writes), its jumps' part encoded once per ``store``: a run's trace is finished when it
    ends and again when it is saved (with its labels, say), the same jumps both times
    (frozen :class:`~automaton.jump.Jump` objects, so an equal list encodes alike), and
    they are most of the header (30 641 at 1024 agents x 30 s: 4.5 MB of JSON)."""
    import copy
    import json

    from .jsonsafe import json_default
    from .jump import jump_dict

    bare = copy.copy(trace)  # the header of a shallow copy without jumps: none made
    bare.jumps = []
    head = bare._header()
    mark = json.dumps(_JUMPS_MARK)
    head["jumps"] = _JUMPS_MARK
    rest = json.dumps(head, default=json_default)
    if rest.count(mark) != 1:  # (the mark in a label, say): the plain way
        return json.dumps(trace._header(), default=json_default)
    memo = store._jumps_json if store is not None else None
    if memo is not None and memo[0] == trace.jumps:
        text = memo[1]
    else:
        text = json.dumps([jump_dict(j) for j in trace.jumps], default=json_default)
        if store is not None:
            store._jumps_json = (list(trace.jumps), text)
    return rest.replace(mark, text, 1)


def npz_entries(trace: Trace, store: NpzStore | None = None) -> dict[str, Any]:
    """The members of ``trace``'s ``.npz``, as :func:`automaton.trace_formats.save_npz`
    names them (the header last; its jumps encoded once per ``store``)."""
    entries: dict[str, Any] = {"t": trace.t}
    for n, v in trace.signals.items():
        if getattr(getattr(v, "dtype", None), "hasobject", False):
            raise ParameterError(f"signal {n!r} holds Python objects (a String or Binary "
                                 f"port); a streamed trace cannot store it.")
        entries[n] = v
    for n, v in trace.modes.items():
        entries[f"{n}.mode"] = v
    for n, v in trace.jump_counts.items():
        entries[f"{n}.j"] = v
    entries["__trace__"] = np.array(_header_text(trace, store))
    return entries


def save_stored_npz(trace: Trace, path: str | Path, t: StoredArray | None = None) -> Path:
    """Save a trace some of whose arrays are stored: in place when ``path`` is the file
    they stream into (amended), else piece by piece into a new file renamed to ``path``.
    ``t``: the stored times to write for ``trace.t`` (the master's, which keeps the
    times it streams in place; a trace's own ``t`` is an array in memory)."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    arrays = [v for d in (trace.signals, trace.modes, trace.jump_counts) for v in d.values()]
    stores = {v.store for v in [*arrays, trace.t if t is None else t]
              if isinstance(v, StoredArray)}
    own = next(iter(stores)) if len(stores) == 1 else None
    entries = npz_entries(trace, own)
    if t is not None:
        entries["t"] = t
    if own is not None and path.exists() and os.path.samefile(own.path, path):
        return own.finish(entries)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    scratch = NpzStore(tmp, {}, 0, True)
    scratch._fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        scratch.finish(entries)
        scratch.close()
        os.replace(tmp, path)
    except BaseException:
        scratch.close()
        tmp.unlink(missing_ok=True)
        raise
    return path
