"""Reading user files safely: what may be read, how much of it, and JSON that cannot crash.

Every file a command reads goes through :func:`check_input` before it is opened: only an
existing regular file is read (a FIFO would block forever, a device or ``/proc`` file would
be read until memory runs out), within a size limit per kind of file. Read errors and
oversized files become a :class:`~teleprim.errors.TeleprimError` naming the file.

The limit can be raised by a parameter of each function or, for every kind at once, by the
environment variable ``TELEPRIM_MAX_INPUT_BYTES``.

JSON is parsed by :func:`read_json`, which measures the nesting depth with a linear scan
before handing the text to :mod:`json` (Python's parser recurses, and a document nested a
few thousand levels deep raises ``RecursionError``), and refuses ``NaN``/``Infinity`` and
integers too long to be a number of this project.
"""

from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from teleprim.errors import ArgumentError, InputFileError, TeleprimError

#: Default size limits in bytes, per kind of input. A 1 kHz, 3-DOF recording of three hours
#: is about 0.6 GB of CSV; models with K = 100 components are well under 1 MB.
SIZE_LIMITS: dict[str, int] = {
    "demo": 2 * 1024**3,
    # A ROS 2 bag's storage file: it also holds topics that are never decoded (images, point
    # clouds); what is kept is bounded by teleprim.data.rosbag.MAX_MESSAGES instead.
    "bag": 16 * 1024**3,
    # Its metadata.yaml, which rosbags parses whole (a few kB a topic).
    "bag metadata": 16 * 1024**2,
    "model": 64 * 1024**2,
    "rig": 1 * 1024**2,
    "sweep": 1 * 1024**2,
    "truth": 512 * 1024**2,
}

#: Deepest JSON nesting accepted. The project's files nest at most about 6 levels.
MAX_JSON_DEPTH = 64

#: Longest integer literal accepted in JSON (digits); longer ones are not numbers of ours.
MAX_JSON_INT_DIGITS = 30


#: Environment variable that, when set, replaces every size limit (bytes; a suffix K, M or G
#: multiplies by 1024, 1024**2 or 1024**3): ``TELEPRIM_MAX_INPUT_BYTES=8G teleprim learn ...``.
LIMIT_VARIABLE = "TELEPRIM_MAX_INPUT_BYTES"

#: Folders of kernel pseudo-files: they claim to be regular files of size 0 and read as
#: anything from an endless stream to an I/O error (``/proc/self/mem``).
PSEUDO_FILESYSTEMS = ("/proc", "/sys")

_SUFFIXES = {"": 1, "K": 1024, "M": 1024**2, "G": 1024**3}


def _reason(exc: OSError) -> str:
    return exc.strerror or exc.__class__.__name__


def size_limit(kind: str, max_bytes: int | None = None) -> int:
    """The size limit in bytes for a kind of input file.

    ``max_bytes`` if given, else :data:`LIMIT_VARIABLE` from the environment if set, else
    ``SIZE_LIMITS[kind]``.

    Raises
    ------
    TeleprimError
        If the environment variable is not a size, or ``max_bytes`` is not positive.
    """
    if max_bytes is not None:
        if isinstance(max_bytes, bool) or int(max_bytes) != max_bytes or max_bytes <= 0:
            raise ArgumentError(f"max_bytes: must be a positive integer, got {max_bytes!r}", "max_bytes")
        return int(max_bytes)
    text = os.environ.get(LIMIT_VARIABLE, "").strip()
    if not text:
        return SIZE_LIMITS[kind]
    number, suffix = (text[:-1], text[-1].upper()) if text[-1:].upper() in "KMG" else (text, "")
    if not number.isdigit() or int(number) <= 0 or len(number) > 15:
        raise TeleprimError(f"{LIMIT_VARIABLE}={text!r}: not a size in bytes (e.g. 4000000000 or 4G)")
    return int(number) * _SUFFIXES[suffix]


def _check_stat(path: Path, st: os.stat_result, kind: str, limit: int) -> None:
    if stat.S_ISDIR(st.st_mode):
        raise InputFileError(f"{path}: is a directory, not a {kind} file")
    if not stat.S_ISREG(st.st_mode):
        what = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
                else "not a regular file")
        raise InputFileError(f"{path}: {what}, not a regular {kind} file")
    if st.st_size > limit:
        raise InputFileError(
            f"{path}: {st.st_size} bytes, more than the {limit}-byte limit for a {kind} file "
            f"(set {LIMIT_VARIABLE} to raise it)"
        )


def check_input(path: str | os.PathLike[str], kind: str, max_bytes: int | None = None) -> Path:
    """Check that ``path`` names a regular file that may be read, within the size limit.

    Only :func:`os.stat` is called: nothing is opened, so a FIFO without a writer cannot block.

    Parameters
    ----------
    path : path-like
        The file.
    kind : str
        A key of :data:`SIZE_LIMITS` (used in the message and for the default limit).
    max_bytes : int, optional
        Size limit; default :func:`size_limit` of ``kind``.

    Returns
    -------
    Path
        ``path`` as a :class:`~pathlib.Path`.

    Raises
    ------
    TeleprimError
        If it does not exist, is not a regular file (directory, FIFO, device, socket, a file
        under ``/proc`` or ``/sys``), cannot be inspected, or is larger than the limit.
    """
    path = Path(path)
    limit = size_limit(kind, max_bytes)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputFileError(f"{path}: no such file") from None
    except (OSError, ValueError) as exc:  # ValueError: a NUL byte in the path
        reason = _reason(exc) if isinstance(exc, OSError) else str(exc)
        raise InputFileError(f"{path}: cannot read ({reason})") from None
    _check_stat(path, st, kind, limit)
    real = os.path.realpath(path)
    if any(real == root or real.startswith(root + os.sep) for root in PSEUDO_FILESYSTEMS):
        raise InputFileError(f"{path}: a kernel pseudo-file under {real.split(os.sep)[1]!r}, not a {kind} file")
    return path


def open_input(path: str | os.PathLike[str], kind: str, max_bytes: int | None = None) -> BinaryIO:
    """Open a checked input file for binary reading (see :func:`check_input`).

    The file is opened without blocking and checked again through its descriptor, so a file
    swapped for a FIFO or a device between the check and the open is refused too.

    Returns
    -------
    binary file object
        The caller closes it.
    """
    path = check_input(path, kind, max_bytes)
    limit = size_limit(kind, max_bytes)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except OSError as exc:
        raise InputFileError(f"{path}: cannot read ({_reason(exc)})") from None
    try:
        _check_stat(path, os.fstat(fd), kind, limit)
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes(path: str | os.PathLike[str], kind: str, max_bytes: int | None = None) -> bytes:
    """The contents of a checked input file (see :func:`check_input`).

    Reads at most the limit plus one byte, so a file that grows while it is read is refused
    rather than read without bound.
    """
    limit = size_limit(kind, max_bytes)
    with open_input(path, kind, max_bytes) as handle:
        try:
            data = handle.read(limit + 1)
        except OSError as exc:
            raise InputFileError(f"{path}: cannot read ({_reason(exc)})") from None
    if len(data) > limit:
        raise InputFileError(f"{path}: more than the {limit}-byte limit for a {kind} file")
    return data


def read_text(path: str | os.PathLike[str], kind: str, max_bytes: int | None = None) -> str:
    """The contents of a checked input file as UTF-8 text (a byte-order mark is dropped)."""
    data = read_bytes(path, kind, max_bytes)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputFileError(f"{path}: not a UTF-8 text file") from None


# A JSON string literal: quotes around non-quote, non-backslash bytes and escape pairs
# (the unrolled form, which the regex engine runs without backtracking).
_JSON_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"', re.DOTALL)
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")


def json_depth(text: str | bytes) -> int:
    """Deepest nesting of ``[`` and ``{`` in JSON text, ignoring brackets inside strings.

    Linear and in C throughout (a regex drops string literals, ``bytes.translate`` keeps the
    brackets, a cumulative sum counts them): about 1 s for 100 MB of JSON.
    """
    data = text.encode("utf-8", "surrogatepass") if isinstance(text, str) else bytes(text)
    outside = _JSON_STRING.sub(b"", data)
    unterminated = outside.find(b'"')
    if unterminated >= 0:  # a string that never closes runs to the end of the text
        outside = outside[:unterminated]
    brackets = outside.translate(None, _NOT_BRACKETS)
    if not brackets:
        return 0
    codes = np.frombuffer(brackets, dtype=np.uint8)
    steps = np.where((codes == ord("[")) | (codes == ord("{")), 1, -1).astype(np.int64)
    return int(max(0, np.cumsum(steps).max()))


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number here")


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_JSON_INT_DIGITS:
        raise ValueError(f"an integer of {len(text)} digits")
    return int(text)


def parse_json(text: str, source: str, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """Parse JSON text with a depth limit, no NaN/Infinity and bounded integer literals.

    Raises
    ------
    TeleprimError
        Naming ``source``, if the text is not JSON or breaks one of the limits.
    """
    # The scan is linear; only texts that pass it reach the recursive parser.
    depth = json_depth(text)
    if depth > max_depth:
        raise InputFileError(f"{source}: JSON nested {depth} levels deep, more than the {max_depth} allowed")
    try:
        return json.loads(text, parse_constant=_reject_constant, parse_int=_bounded_int)
    except json.JSONDecodeError as exc:
        raise InputFileError(f"{source}: not a JSON file (line {exc.lineno}: {exc.msg})") from None
    except (ValueError, RecursionError) as exc:
        raise InputFileError(f"{source}: not a valid JSON file ({str(exc).splitlines()[0]})") from None


def read_json(path: str | os.PathLike[str], kind: str, max_bytes: int | None = None) -> Any:
    """Read and parse a checked JSON input file (see :func:`check_input`, :func:`parse_json`)."""
    return parse_json(read_text(path, kind, max_bytes), str(path))
