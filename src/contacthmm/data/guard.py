"""The guarded reading layer every reader stands on: one :class:`~contacthmm.errors.DataError`
for whatever a damaged file makes a library raise, and size caps checked before allocating.

A reader runs its library calls inside :func:`guarded` and says, as it goes, which key or
field it is reading (:meth:`Reading.at`); any exception that is not already a
:class:`~contacthmm.errors.ContactHMMError` (``OSError``, ``zlib.error``, ``UnicodeDecodeError``,
pyarrow's, h5py's and rosbags' errors, a ``TypeError`` or ``ValueError`` of a numpy conversion)
becomes one ``DataError`` naming the file, that key, what was found (the library's reason) and
what was expected.  A damaged header can claim any size, so a reader checks a claimed size
with :func:`check_size` before it allocates: at most :data:`MAX_ARRAY_BYTES` per array, and
never more than the bytes the file can hold.
"""

from __future__ import annotations

import math
import os
import zipfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from contacthmm.errors import ContactHMMError, DataError

__all__ = ["DEFLATE_MAX_RATIO", "MAX_ARRAY_BYTES", "Reading", "check_size", "guarded", "integer", "read_npy",
           "read_npz"]

#: Largest array (bytes) a reader allocates for one key or field of a file: 4 GiB, far above
#: any trajectory or tactile recording (a million samples of 500 float64 columns), well below
#: what would exhaust a workstation.  A file whose header claims more is refused before
#: anything is allocated; split a larger recording into several files.
MAX_ARRAY_BYTES = 2**32

#: Deflate (the compression of ``.npz`` members) expands at most 1032-fold (its limit for a run
#: of one byte value): a member whose header claims more bytes than its compressed size allows
#: is damaged, and is refused before it is decompressed.
DEFLATE_MAX_RATIO = 1032


class Reading:
    """Where a reader is: the file, what it holds, and the key or field being read.

    Attributes
    ----------
    source : str
        The file (or folder) as the user named it.
    what : str
        What the file should be (``"a trajectory .npz file"``), for the message.
    key : str or None
        The key, field or dataset path being read (``"array 'states'"``, ``"data/demo_0/actions"``).
    expected : str or None
        What that key should hold (``"a float64 array"``).
    """

    def __init__(self, source, what: str, key: str | None = None, expected: str | None = None,
                 error: type = DataError):
        self.source, self.what, self.key, self.expected = str(source), what, key, expected
        self.error_type = error

    def at(self, key: str | None, expected: str | None = None) -> "Reading":
        """Name the key now being read (and what it should hold); returns self."""
        self.key, self.expected = key, expected
        return self

    def error(self, found: str, expected: str | None = None) -> DataError:
        """The DataError for what was found at the current key."""
        where = f"cannot read {self.source}: {self.key}" if self.key else f"cannot read {self.source}"
        want = expected or self.expected or self.what
        return self.error_type(f"{where}: {found}; expected {want}")


@contextmanager
def guarded(source, what: str, key: str | None = None, expected: str | None = None, *, error: type = DataError):
    """Turn every failure of a reading library inside the block into one DataError.

    Parameters
    ----------
    source : str or path-like
        The file (named in the message).
    what : str
        What the file should be, e.g. ``"a robomimic HDF5 file"``.
    key, expected : str, optional
        The key being read first and what it should hold; update them with :meth:`Reading.at`.
    error : subclass of DataError, default DataError
        The class of the error raised (e.g. the import map's ``MapError``).

    Yields
    ------
    Reading

    Raises
    ------
    DataError
        ``"cannot read <file>: <key>: <ExceptionType>: <reason>; expected <what>"`` for any
        exception but a :class:`~contacthmm.errors.ContactHMMError` (passed on unchanged);
        a ``MemoryError`` says that the key is too large to read.
    """
    r = Reading(source, what, key, expected, error)
    try:
        yield r
    except ContactHMMError:
        raise
    except MemoryError:
        raise r.error("too large to read into memory (a damaged size, or a recording larger than the memory)",
                      "a smaller file: split the recording") from None
    except RecursionError:
        raise r.error("nested too deeply to read") from None
    except Exception as exc:  # the reading library's own error types, whatever they are
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else "no reason given"
        kind = type(exc).__name__ if type(exc).__module__ == "builtins" else \
            f"{type(exc).__module__.split('.')[0]}.{type(exc).__name__}"  # zlib.error, h5py's, pyarrow's
        raise r.error(f"{kind}: {reason[:300]}") from None


def check_size(r: Reading, shape, itemsize: int, available: int | None = None) -> int:
    """Refuse a claimed array size before allocating it; returns the size in bytes.

    Parameters
    ----------
    r : Reading
        Names the file and key in the message.
    shape : tuple of int
        The claimed shape (from a header).
    itemsize : int
        Bytes per element.
    available : int, optional
        Bytes the file can hold for this array (a claim beyond it is damage).

    Raises
    ------
    DataError
        A negative dimension, more than :data:`MAX_ARRAY_BYTES`, or more than ``available``.
    """
    dims = [int(n) for n in shape]
    if any(n < 0 for n in dims):
        raise r.error(f"the header claims the shape {tuple(dims)}", "non-negative dimensions")
    nbytes = math.prod(dims) * int(itemsize)
    if nbytes > MAX_ARRAY_BYTES:
        raise r.error(f"the header claims {nbytes} bytes (shape {tuple(dims)})",
                      f"at most {MAX_ARRAY_BYTES} bytes per array (contacthmm.data.guard.MAX_ARRAY_BYTES); "
                      "split the recording into smaller files")
    if available is not None and nbytes > available:
        raise r.error(f"the header claims {nbytes} bytes (shape {tuple(dims)}) but the file holds "
                      f"{max(int(available), 0)} for it (truncated or damaged)", "a complete file")
    return nbytes


def integer(r: Reading, value, what: str, lo: int = 0, hi: int | None = None) -> int:
    """``value`` as an int, when it is a whole number (int or numpy integer, not bool) in
    [lo, hi]; else the DataError naming ``what``, the value found and the range."""
    v = value.item() if isinstance(value, np.ndarray) and value.size == 1 else value
    if isinstance(v, np.generic):
        v = v.item()
    rng = f">= {lo}" if hi is None else f"from {lo} to {hi}"
    if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
        shown = repr(v) if not isinstance(v, (bytes, str)) or len(v) < 60 else f"{type(v).__name__} of {len(v)}"
        raise r.error(f"{what} is {shown}", f"an integer {rng}")
    return int(v)


def _npy_header(fh):
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(fh)
    if version == (2, 0):
        return np.lib.format.read_array_header_2_0(fh)
    return np.lib.format._read_array_header(fh, version)  # 3.0 (utf-8 field names): no public reader


def _check_header(fh, r: Reading, available: int):
    shape, _fortran, dtype = _npy_header(fh)
    if dtype.hasobject:
        raise r.error("an object array (it would need pickle, which is never loaded)",
                      "numbers or strings (save them as such)")
    check_size(r, shape, dtype.itemsize, available - fh.tell())


def read_npy(path, what: str = "a .npy array") -> np.ndarray:
    """One ``.npy`` array, its header's size checked against the file before reading.

    Raises
    ------
    DataError
        Missing, unreadable, not an array, an object array, a claimed size beyond the file or
        :data:`MAX_ARRAY_BYTES`.
    """
    with guarded(path, what) as r:
        try:
            size = os.path.getsize(path)
        except FileNotFoundError:
            raise r.error("no such file") from None
        with open(path, "rb") as fh:
            _check_header(fh, r, size)
        return np.load(path, allow_pickle=False)


def read_npz(path, what: str = "an .npz file of arrays") -> dict:
    """Every array of an ``.npz`` file (key -> array), each member checked before it is read.

    A member's uncompressed size must fit its compressed size (:data:`DEFLATE_MAX_RATIO`) and
    the file, and its ``.npy`` header's shape must fit the member; then it is read with
    ``allow_pickle=False``.  Damage anywhere (a truncated archive, a bad CRC, ``zlib.error``,
    a damaged header) is a DataError naming the file and the array.

    Returns
    -------
    dict str -> numpy.ndarray
        In the archive's order; keys without the ``.npy`` suffix (as ``numpy.load`` names them).
    """
    with guarded(path, what) as r:
        if Path(path).is_dir():
            raise r.error("a folder", "a file")
        try:
            size = os.path.getsize(path)
        except FileNotFoundError:
            raise r.error("no such file") from None
        with open(path, "rb"):
            pass  # unreadable (permissions, a folder, a link loop): the system's reason, before anything else
        if not zipfile.is_zipfile(path):
            raise r.error("not a zip archive of arrays")
        out = {}
        with zipfile.ZipFile(path) as zf:
            members = zf.infolist()
            if sum(i.compress_size for i in members) > size:
                raise r.error(f"the archive's directory claims more bytes than the file's {size} (damaged)",
                              "a complete file")
            for info in members:
                key = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
                r.at(f"array {key!r}")
                limit = info.compress_size if info.compress_type == zipfile.ZIP_STORED else \
                    info.compress_size * DEFLATE_MAX_RATIO + 1024
                if info.file_size > limit:
                    raise r.error(f"the archive claims {info.file_size} bytes from {info.compress_size} compressed "
                                  "(more than compression can give: damaged)", "a complete file")
                check_size(r, (info.file_size,), 1)
                with zf.open(info) as fh:
                    if fh.read(6) != b"\x93NUMPY":
                        raise r.error("not a numpy array (no .npy header)")
                with zf.open(info) as fh:
                    _check_header(fh, r, info.file_size)
                if key in out:
                    raise r.error("the key appears twice in the archive (damaged)", "one member per key")
                with zf.open(info) as fh:
                    out[key] = np.lib.format.read_array(fh, allow_pickle=False)
                    # numpy stops at the array's last byte; reading on to the member's end makes
                    # zipfile check the CRC, so damaged data is never returned as numbers
                    if fh.read(1):
                        raise r.error("bytes after the array's data (damaged)")
        r.at(None)
        return out
