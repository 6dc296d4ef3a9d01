"""Reading user files safely: what may be read, how much of it, and JSON that cannot crash.

Every file a command reads goes through :func:`check_input` before it is opened: only an
existing regular file is read (a FIFO would block forever, a device or ``/proc`` file would
be read until memory runs out), within a size limit per kind of file. Read errors and
oversized files become a :class:`~teleprim.errors.TeleprimError` naming the file.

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
from typing import Any

import numpy as np

from teleprim.errors import TeleprimError

#: Default size limits in bytes, per kind of input. A 1 kHz, 3-DOF recording of three hours
#: is about 0.6 GB of CSV; models with K = 100 components are well under 1 MB.
SIZE_LIMITS: dict[str, int] = {
    "demo": 2 * 1024**3,
    "model": 64 * 1024**2,
    "rig": 1 * 1024**2,
    "truth": 512 * 1024**2,
}

#: Deepest JSON nesting accepted. The project's files nest at most about 6 levels.
MAX_JSON_DEPTH = 64

#: Longest integer literal accepted in JSON (digits); longer ones are not numbers of ours.
MAX_JSON_INT_DIGITS = 30


def _reason(exc: OSError) -> str:
    return exc.strerror or exc.__class__.__name__


def check_input(path: str | os.PathLike[str], kind: str, max_bytes: int | None = None) -> Path:
    """Check that ``path`` names a regular file that may be read, within the size limit.

    Parameters
    ----------
    path : path-like
        The file.
    kind : str
        A key of :data:`SIZE_LIMITS` (used in the message and for the default limit).
    max_bytes : int, optional
        Size limit; default ``SIZE_LIMITS[kind]``.

    Returns
    -------
    Path
        ``path`` as a :class:`~pathlib.Path`.

    Raises
    ------
    TeleprimError
        If it does not exist, is not a regular file (directory, FIFO, device, socket), cannot
        be inspected, or is larger than the limit.
    """
    path = Path(path)
    limit = SIZE_LIMITS[kind] if max_bytes is None else int(max_bytes)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise TeleprimError(f"{path}: no such file") from None
    except OSError as exc:
        raise TeleprimError(f"{path}: cannot read ({_reason(exc)})") from None
    if stat.S_ISDIR(st.st_mode):
        raise TeleprimError(f"{path}: is a directory, not a {kind} file")
    if not stat.S_ISREG(st.st_mode):
        raise TeleprimError(f"{path}: not a regular file (a device, FIFO or socket); give a {kind} file")
    if st.st_size > limit:
        raise TeleprimError(f"{path}: {st.st_size} bytes, more than the {limit}-byte limit for a {kind} file")
    return path


def read_bytes(path: str | os.PathLike[str], kind: str, max_bytes: int | None = None) -> bytes:
    """The contents of a checked input file (see :func:`check_input`).

    Reads at most the limit plus one byte, so a file that grows while it is read is refused
    rather than read without bound.
    """
    path = check_input(path, kind, max_bytes)
    limit = SIZE_LIMITS[kind] if max_bytes is None else int(max_bytes)
    try:
        with open(path, "rb") as handle:
            data = handle.read(limit + 1)
    except OSError as exc:
        raise TeleprimError(f"{path}: cannot read ({_reason(exc)})") from None
    if len(data) > limit:
        raise TeleprimError(f"{path}: more than the {limit}-byte limit for a {kind} file")
    return data


def read_text(path: str | os.PathLike[str], kind: str, max_bytes: int | None = None) -> str:
    """The contents of a checked input file as UTF-8 text (a byte-order mark is dropped)."""
    data = read_bytes(path, kind, max_bytes)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise TeleprimError(f"{path}: not a UTF-8 text file") from None


#: A complete JSON string literal (escapes included).
_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)


def json_depth(text: str) -> int:
    """Deepest nesting of ``[`` and ``{`` in JSON text, ignoring brackets inside strings.

    Vectorised (a regex drops the strings, numpy sums the brackets): a character loop in
    Python took 16 s on a 59 MB model file. Text after an unterminated string is ignored,
    as inside a string.
    """
    bare = _JSON_STRING.sub("0", text)
    quote = bare.find('"')
    if quote >= 0:
        bare = bare[:quote]
    b = np.frombuffer(bare.encode("utf-8", "surrogatepass"), dtype=np.uint8)
    where = np.flatnonzero((b == 0x5B) | (b == 0x7B) | (b == 0x5D) | (b == 0x7D))  # [ { ] }
    if where.size == 0:
        return 0
    step = np.where((b[where] == 0x5B) | (b[where] == 0x7B), 1, -1)
    return max(int(np.cumsum(step).max()), 0)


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
    # The regex-free scan is linear; only texts that pass it reach the recursive parser.
    depth = json_depth(text)
    if depth > max_depth:
        raise TeleprimError(f"{source}: JSON nested {depth} levels deep, more than the {max_depth} allowed")
    try:
        return json.loads(text, parse_constant=_reject_constant, parse_int=_bounded_int)
    except json.JSONDecodeError as exc:
        raise TeleprimError(f"{source}: not a JSON file (line {exc.lineno}: {exc.msg})") from None
    except (ValueError, RecursionError) as exc:
        raise TeleprimError(f"{source}: not a valid JSON file ({str(exc).splitlines()[0]})") from None


def read_json(path: str | os.PathLike[str], kind: str, max_bytes: int | None = None) -> Any:
    """Read and parse a checked JSON input file (see :func:`check_input`, :func:`parse_json`)."""
    return parse_json(read_text(path, kind, max_bytes), str(path))
