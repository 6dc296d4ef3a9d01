"""Numeric CSV tables read fast, in bounded memory, refusing a bad line as soon as it is met.

A recording of three hours at 1 kHz is ten million rows. The file is read in chunks of
whole lines; pyarrow's C++ CSV reader parses each chunk straight into float64 columns
(``pyarrow.csv.read_csv``; 1.3x less CPU than numpy's ``loadtxt`` and 1.1-1.3x less than
pyarrow reading the whole file at once: ``python bench/io.py``), the caller's check runs on
the chunk's values before the next chunk is read, and the columns are copied into arrays
reserved once. Memory is the output plus a chunk (1.2x the output for 10 M rows), not
Python objects per value. When a chunk fails to parse, the bad line is found by bisecting
the chunk with the same parser (a few dozen parses of ever smaller pieces), so that its
line number in the file is exact and what is accepted is exactly what the parser accepts.

Lines that are empty or hold only blanks are skipped anywhere; a byte-order mark before the
header is dropped; the header is parsed by :mod:`csv` (quotes allowed) and its names stripped.
"""

from __future__ import annotations

import csv
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from teleprim.errors import InputFileError
from teleprim.inputs import open_input

if TYPE_CHECKING:  # pragma: no cover
    import pyarrow as pa

# pyarrow is imported where a table is read, not with this module: commands that read no
# CSV (and ``learn`` on NPZ demos) do not load it.

#: Bytes of file per parsed chunk: large enough that the parser's per-call cost vanishes,
#: small enough that a bad line is refused within a fraction of a second of being reached.
CHUNK_BYTES = 16 * 1024**2

#: Longest header line accepted (bytes).
MAX_HEADER_BYTES = 1024**2

_BLANKS = " \t\r\n\x0b\x0c"

#: ``check(first, rest, before) -> (row, reason) | None``: the first bad row of a chunk
#: (``first`` shape (m,), ``rest`` shape (m, C - 1), ``before`` the previous chunk's last
#: first-column value or None).
RowCheck = Callable[[np.ndarray, np.ndarray, "float | None"], "tuple[int, str] | None"]


@dataclass(frozen=True)
class Table:
    """A numeric CSV table.

    Attributes
    ----------
    names : tuple of str
        Header names, stripped.
    first : array, shape (n,)
        The first column.
    rest : array, shape (n, C - 1)
        The other columns.
    """

    names: tuple[str, ...]
    first: np.ndarray
    rest: np.ndarray

    def as_array(self) -> np.ndarray:
        """All columns, shape (n, C)."""
        return np.column_stack([self.first, self.rest])


# A line of blanks only (pyarrow skips empty lines, not these): such runs are deleted,
# which keeps every line end and so every line number.
_BLANK_LINE = re.compile(rb"(?<![^\r\n])[ \t\x0b\x0c]+(?![^\r\n])")


def _parser(n_columns: int, threads: bool) -> Callable[[memoryview], pa.Table]:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    names = [f"c{i}" for i in range(n_columns)]
    read = pacsv.ReadOptions(column_names=names, use_threads=threads, block_size=1 << 22)
    parse = pacsv.ParseOptions()
    convert = pacsv.ConvertOptions(
        column_types={n: pa.float64() for n in names},
        # No value stands for a missing one: "", "NA" or "null" are not numbers.
        null_values=[], strings_can_be_null=False, quoted_strings_can_be_null=False,
    )

    def parse_chunk(data: memoryview) -> pa.Table:
        return pacsv.read_csv(pa.py_buffer(data), read_options=read, parse_options=parse,
                              convert_options=convert)

    return parse_chunk


def _count_lines(data: memoryview | bytes, term: bytes) -> int:
    data = bytes(data) if isinstance(data, memoryview) else data
    n = data.count(term)
    return n + (1 if data and not data.endswith(term) else 0)


def _nonblank_lines(data: memoryview, term: bytes) -> np.ndarray:
    """Indices (0-based) of the lines of ``data`` that are not blank: the parsed rows."""
    lines = bytes(data).split(term)
    if lines and not lines[-1]:
        lines.pop()
    return np.flatnonzero([bool(line.strip(_BLANKS.encode())) for line in lines])


_PARSE_ERROR = re.compile(r"column #(\d+).*?invalid value '(.*)'", re.DOTALL)


def _describe(line: bytes, names: Sequence[str], error: str) -> str:
    """Why one line failed to parse: its field count, or the field that is not a number."""
    text = line.decode("utf-8", "replace").rstrip("\r\n")
    try:
        fields = next(csv.reader([text]), [])
    except csv.Error:
        fields = None
    if fields is not None and len(fields) != len(names):
        return f"has {len(fields)} fields, header has {len(names)}"
    match = _PARSE_ERROR.search(error)
    if match and int(match.group(1)) < len(names):
        value = match.group(2)
        shown = value if len(value) <= 40 else value[:37] + "..."
        return f"holds {shown!r} in column {names[int(match.group(1))]!r}, not a number"
    return "holds a value that is not a number"


def _locate(data: memoryview, term: bytes, line0: int, parse, names) -> tuple[int, str]:
    """Line number (1-based, in the file) and description of the first line that fails."""
    import pyarrow as pa

    base = line0
    while _count_lines(data, term) > 1:
        raw = bytes(data)
        cut = raw.find(term, len(raw) // 2)
        if cut < 0 or cut + len(term) >= len(raw):
            cut = raw.rfind(term, 0, len(raw) // 2)
        left = data[: cut + len(term)]
        try:
            parse(left)
        except pa.ArrowInvalid:
            data = left
        else:
            base += _count_lines(left, term)
            data = data[cut + len(term):]
    try:
        parse(data)
    except pa.ArrowInvalid as exc:
        return base, _describe(bytes(data), names, str(exc))
    # Fails only together with its neighbours (a quote spanning lines, say).
    return base, "starts a stretch that is not valid CSV"


class _Columns:
    """Float64 output: ``first`` (n,) and ``rest`` (n, C - 1), reserved once for the most rows
    the file can hold.

    A row takes at least ``2 C`` bytes (C one-character fields, C - 1 commas, a line end),
    so ``bytes / 2C`` rows bound the output. That much is reserved as untouched memory
    (numpy's large allocations are mappings whose pages become resident only when written),
    so the resident memory is that of the rows read and the arrays never move: no copy, and
    no moment with two versions of them alive. Where the system refuses the reservation
    (strict overcommit), the arrays start at an estimate and grow.
    """

    def __init__(self, n_columns: int, data_bytes: int) -> None:
        self.n = 0
        bound = data_bytes // (2 * n_columns) + 1
        try:
            self.first = np.empty(bound)
            self.rest = np.empty((bound, n_columns - 1))
            self.estimated = False
        except MemoryError:
            self.first = np.empty(0)
            self.rest = np.empty((0, n_columns - 1))
            self.estimated = True

    def reserve(self, need: int) -> None:
        if need <= self.first.shape[0]:
            return
        cap = max(need, int(self.first.shape[0] * 1.25) + 1024)
        first, rest = np.empty(cap), np.empty((cap, self.rest.shape[1]))
        first[: self.n] = self.first[: self.n]
        rest[: self.n] = self.rest[: self.n]
        self.first, self.rest = first, rest

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        first, rest = self.first[: self.n], self.rest[: self.n]
        if self.estimated and self.n < 0.9 * self.first.shape[0]:  # over-estimated: give it back
            first, rest = first.copy(), rest.copy()
        return first, rest


def _read_header(handle, path) -> tuple[list[str], int, bytes, int]:
    """Header names, its line number, the line terminator and the offset of the data."""
    line_no, offset = 0, 0
    while True:
        raw = handle.readline(MAX_HEADER_BYTES + 1)
        if not raw:
            raise InputFileError(f"{path}: empty file")
        line_no += 1
        term = b"\n"
        body = raw[:-1] if raw.endswith(b"\n") else raw
        if b"\r" in body.rstrip(b"\r"):  # old Mac line ends: lines end at a lone CR
            term = b"\r"
            raw = raw[: raw.index(b"\r") + 1]
        elif len(raw) > MAX_HEADER_BYTES:
            raise InputFileError(f"{path}: line {line_no} is longer than {MAX_HEADER_BYTES} bytes")
        offset += len(raw)
        try:
            text = raw.decode("utf-8-sig" if line_no == 1 else "utf-8")
        except UnicodeDecodeError:
            raise InputFileError(f"{path}: not a UTF-8 text CSV file (line {line_no})") from None
        if text.strip(_BLANKS):
            break
    try:
        fields = next(csv.reader([text.rstrip("\r\n")]))
    except csv.Error as exc:
        raise InputFileError(f"{path}: line {line_no}: not a CSV header ({exc})") from None
    handle.seek(offset)
    return [f.strip() for f in fields], line_no, term, offset


def read_table(
    path: str | os.PathLike[str],
    kind: str,
    check_header: Callable[[list[str]], None] | None = None,
    check_rows: RowCheck | None = None,
    max_bytes: int | None = None,
    chunk_bytes: int = CHUNK_BYTES,
) -> Table:
    """Read a numeric CSV file with a header row.

    Parameters
    ----------
    path : path-like
    kind : str
        Kind of input (a key of :data:`teleprim.inputs.SIZE_LIMITS`), for the checks and
        messages.
    check_header : callable, optional
        Called with the stripped header names before any data is read; raises
        :class:`TeleprimError` to refuse them.
    check_rows : callable, optional
        See :data:`RowCheck`; called on every chunk as it is parsed, so a bad row is
        refused before the rest of the file is read.
    max_bytes : int, optional
        Size limit (default: :func:`teleprim.inputs.size_limit` of ``kind``).
    chunk_bytes : int
        Bytes read and parsed at a time.

    Returns
    -------
    Table

    Raises
    ------
    TeleprimError
        Naming the file, and the line where there is one: not a regular readable file, too
        large, not UTF-8, no header, a line with the wrong number of fields or a value that
        is not a number, a row refused by ``check_rows``, no data rows.
    """
    import pyarrow as pa

    with open_input(path, kind, max_bytes) as handle:
        try:
            return _read(handle, path, check_header, check_rows, chunk_bytes)
        except OSError as exc:
            raise InputFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
        finally:
            pa.default_memory_pool().release_unused()  # the chunks' columns, cached by the pool


def _read(handle, path, check_header, check_rows, chunk_bytes) -> Table:
    import pyarrow as pa

    names, header_line, term, offset = _read_header(handle, path)
    if check_header is not None:
        check_header(names)
    # One thread: as fast as pyarrow's pool on 2 shared cores (measured), and no pool
    # threads alive at exit, where Arrow's teardown can abort the process (apache/arrow#34314:
    # one `teleprim learn` in about 60 ended in SIGABRT after its error message).
    parse = _parser(len(names), threads=False)
    size = os.fstat(handle.fileno()).st_size
    out = _Columns(len(names), size - offset)
    line0 = header_line + 1  # file line of the chunk's first line
    before = None
    # One buffer, refilled in place: the unparsed tail of a chunk moves to its front.
    buf = bytearray(chunk_bytes)
    held = 0
    while True:
        if held == len(buf):  # a line longer than the buffer: make room
            bigger = bytearray(2 * len(buf))
            bigger[:held] = buf
            buf = bigger
        view = memoryview(buf)
        got = handle.readinto(view[held:])
        end = held + got
        if got:
            cut = buf.rfind(term, 0, end) + len(term)
            if cut < len(term):  # no line end yet
                held = end
                continue
        else:
            cut = end
        if not cut:
            break
        chunk_view = view[:cut]
        try:
            chunk = parse(chunk_view)
        except pa.ArrowInvalid:
            chunk_view = memoryview(_BLANK_LINE.sub(b"", chunk_view))
            try:
                chunk = parse(chunk_view)
            except pa.ArrowInvalid:
                line, why = _locate(chunk_view, term, line0, parse, names)
                raise InputFileError(f"{path}: line {line} {why}") from None
        m = chunk.num_rows
        # Line ends counted by numpy: a few times faster than bytearray.count.
        n_lines = int(np.count_nonzero(np.frombuffer(buf, np.uint8, count=cut) == term[0]))
        n_lines += 0 if buf[cut - 1:cut] == term else 1
        if m:
            if out.n == 0 and out.estimated:  # size the output from the first chunk's rows
                out.reserve(int(m * (size - offset) / cut * 1.05) + 16)
            start = out.n
            out.reserve(start + m)
            first = out.first[start: start + m]
            others = out.rest[start: start + m]
            first[:] = chunk.column(0).to_numpy()
            for j in range(1, len(names)):
                others[:, j - 1] = chunk.column(j).to_numpy()
            if check_rows is not None:
                problem = check_rows(first, others, before)
                if problem is not None:
                    row, reason = problem
                    lines = np.arange(m) if m == n_lines else _nonblank_lines(chunk_view, term)
                    raise InputFileError(
                        f"{path}: {reason} at line {line0 + int(lines[row])} (data row {start + row + 1})"
                    )
            out.n += m
            before = float(first[-1])
        del chunk, chunk_view
        line0 += n_lines
        tail = end - cut
        buf[:tail] = buf[cut:end]
        held = tail
    if out.n == 0:
        raise InputFileError(f"{path}: header only, no samples")
    first, others = out.arrays()
    return Table(names=tuple(names), first=first, rest=others)
