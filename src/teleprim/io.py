"""Atomic file output: write to a temporary file beside the target, then rename.

A failure half-way leaves no partial output behind, and an existing file is replaced
only once the new content is complete. Several outputs of one command are written as a
group: every temporary file is complete before the first rename.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from teleprim.errors import TeleprimError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _temp_beside(path: Path) -> tuple[int, str]:
    directory = path.parent if str(path.parent) else Path(".")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        if path.is_dir():
            raise TeleprimError(f"{path}: is a directory, cannot write a file there")
        return tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise TeleprimError(f"{path}: cannot write ({exc.strerror or exc.__class__.__name__})") from None


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[io.TextIOBase]:
    """Open a temporary file next to ``path``; rename it over ``path`` on success.

    Raises
    ------
    TeleprimError
        If the directory cannot be created or written.
    """
    path = Path(path)
    fd, tmp = _temp_beside(path)
    try:
        with os.fdopen(fd, mode, newline="" if "b" not in mode else None) as handle:
            yield handle
        # mkstemp creates 0600; give the file the permissions a plain open() would.
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise TeleprimError(f"{path}: cannot write ({exc.strerror or exc.__class__.__name__})") from None
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    write_all([(path, text)])


def write_all(outputs: Sequence[tuple[str | os.PathLike[str], str | bytes]]) -> list[Path]:
    """Write several files (text or bytes) so that either all of them appear or none does.

    Every temporary file is written completely before any is renamed into place; folders
    are created here, so a failure before this call leaves nothing behind.

    Raises
    ------
    TeleprimError
        If a folder cannot be created or a file cannot be written.
    """
    staged: list[tuple[str, Path]] = []
    try:
        for path, content in outputs:
            path = Path(path)
            fd, tmp = _temp_beside(path)
            staged.append((tmp, path))
            data = content.encode("utf-8") if isinstance(content, str) else bytes(content)
            try:
                with os.fdopen(fd, "wb") as handle:
                    handle.write(data)
                os.chmod(tmp, 0o666 & ~_umask())
            except OSError as exc:
                raise TeleprimError(f"{path}: cannot write ({exc.strerror or exc.__class__.__name__})") from None
        for tmp, path in staged:
            try:
                os.replace(tmp, path)
            except OSError as exc:
                raise TeleprimError(f"{path}: cannot write ({exc.strerror or exc.__class__.__name__})") from None
    finally:
        for tmp, _ in staged:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
    return [Path(p) for p, _ in outputs]


def json_ready(obj: Any) -> Any:
    """``obj`` with numpy types turned into plain Python ones and non-finite floats into None."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


def csv_text(header: Sequence[str], columns: Sequence[np.ndarray]) -> str:
    """Equal-length columns as CSV text with a header row.

    Parameters
    ----------
    header : sequence of str
        Column names.
    columns : sequence of array, each shape (n_rows,)
        Column values; floats are written with 10 significant digits, integers as such.
    """
    if len(header) != len(columns):
        raise ValueError("header and columns differ in length")
    if len({len(c) for c in columns}) > 1:
        raise ValueError("columns differ in length")
    formatted = []
    for c in columns:
        c = np.asarray(c)
        if np.issubdtype(c.dtype, np.integer):
            formatted.append([str(int(v)) for v in c])
        elif c.dtype.kind in "UOSb":
            formatted.append([str(v) for v in c])
        else:
            formatted.append([f"{float(v):.10g}" for v in c])
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(zip(*formatted))
    return buf.getvalue()


def write_csv(
    path: str | os.PathLike[str], header: Sequence[str], columns: Sequence[np.ndarray]
) -> None:
    """Write equal-length columns as a CSV file with a header row, atomically."""
    write_text(path, csv_text(header, columns))
