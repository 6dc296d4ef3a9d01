"""Atomic file output: write to a temporary file beside the target, then rename.

A failure half-way leaves no partial output behind, and an existing file is replaced
only once the new content is complete.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[io.TextIOBase]:
    """Open a temporary file next to ``path``; rename it over ``path`` on success."""
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    directory.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, mode, newline="" if "b" not in mode else None) as handle:
            yield handle
        # mkstemp creates 0600; give the file the permissions a plain open() would.
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_open(path) as handle:
        handle.write(text)


def write_csv(
    path: str | os.PathLike[str], header: Sequence[str], columns: Sequence[np.ndarray]
) -> None:
    """Write equal-length columns as a CSV file with a header row, atomically.

    Parameters
    ----------
    path : path-like
        Target file.
    header : sequence of str
        Column names.
    columns : sequence of array, each shape (n_rows,)
        Column values; floats are written with 10 significant digits.
    """
    if len(header) != len(columns):
        raise ValueError("header and columns differ in length")
    n = {len(c) for c in columns}
    if len(n) > 1:
        raise ValueError("columns differ in length")
    with atomic_open(path) as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        formatted = []
        for c in columns:
            c = np.asarray(c)
            if np.issubdtype(c.dtype, np.integer):
                formatted.append([str(int(v)) for v in c])
            else:
                formatted.append([f"{float(v):.10g}" for v in c])
        writer.writerows(zip(*formatted))
