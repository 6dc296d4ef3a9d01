"""Safe file output: nothing a command writes ever destroys anything.

- :func:`check_outputs` refuses, before any work, an output path that is one of the
  command's inputs or another of its outputs (compared by device and inode where the file
  exists, by resolved path otherwise, so symbolic links, ``..`` and hard links are seen
  through), and an output that exists but is not a regular file: a directory, FIFO, device,
  socket, or a symbolic link (never written *through*: a link planted at an output path
  could otherwise aim the write at any file the user may write).
- Single files are written to a temporary file beside the target (``.NAME.XXXX.tmp``),
  then renamed over it; several files of one command are all staged first, then renamed
  in one go, with rollback if a rename fails (:func:`write_all`). A file too large to build
  in memory is given as a :data:`Writer`, which streams it into its temporary file.
- A folder of outputs (:func:`staged_folder`, :func:`write_folder`) is staged in a
  temporary folder, then moved into place whole: renamed as a whole if the target does not
  exist yet, otherwise file by file with rollback; other files already in the target are
  left alone.
- SIGINT and SIGTERM are deferred (:func:`shielded`) while temporary files are created or
  removed and while the final renames run, so an interrupt at any moment either leaves the
  previous outputs and no temporary file, or, once the renames have begun, lets them
  finish: an interrupt never leaves half the outputs replaced.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import shutil
import stat
import tempfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from teleprim.errors import OutputError
from teleprim.interrupts import (  # noqa: F401 - part of this module's interface
    Interrupted,
    _state,
    outputs_committed,
    reset_committed,
    shielded,
)

PathLike = str | os.PathLike[str]

#: An output written by its own means: called with the path of its (empty) temporary file,
#: it writes the whole file there, e.g. a library's streaming writer opening that path.
Writer = Callable[[Path], None]

def _reason(exc: OSError) -> str:
    return exc.strerror or exc.__class__.__name__


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# --- which paths may be written --------------------------------------------------------------


def _identities(path: Path) -> set[tuple]:
    """Keys under which two paths name the same file: the inode if it exists, else the
    resolved path (both, when it exists: a new output may resolve to an existing input)."""
    keys: set[tuple] = {("path", os.path.realpath(path))}
    with contextlib.suppress(OSError, ValueError):
        st = os.stat(path)
        keys.add(("inode", st.st_dev, st.st_ino))
    return keys


def _check_target(path: Path) -> None:
    """Refuse a path that exists but is not a regular file, or lies under a non-folder."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        parent = path.parent
        while True:
            try:
                pst = os.stat(parent)
            except FileNotFoundError:
                if parent == parent.parent:
                    return
                parent = parent.parent
                continue
            except OSError as exc:
                raise OutputError(f"{path}: cannot write ({_reason(exc)})") from None
            if not stat.S_ISDIR(pst.st_mode):
                raise OutputError(f"{path}: cannot write, {parent} is not a directory") from None
            return
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({_reason(exc)})") from None
    if stat.S_ISLNK(st.st_mode):
        raise OutputError(f"{path}: is a symbolic link; refusing to write through it "
                            "(remove it, or give the path of the file it points to)")
    if stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{path}: is a directory, cannot write a file there")
    if not stat.S_ISREG(st.st_mode):
        raise OutputError(f"{path}: exists and is not a regular file (a device, FIFO or socket); "
                            "refusing to replace it")


def check_folder(path: PathLike) -> Path:
    """Check that ``path`` may be an output folder: absent, or an existing directory (or a
    symbolic link to one: the folder's files are written inside it).

    Raises
    ------
    TeleprimError
        If it exists and is not a directory, or lies under a path that is not one.
    """
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        if os.path.lexists(path):
            raise OutputError(f"{path}: is a broken symbolic link, not a folder") from None
        _check_target(path)
        return path
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({_reason(exc)})") from None
    if not stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{path}: exists and is not a directory")
    return path


def check_outputs(inputs: Iterable[PathLike] = (), outputs: Iterable[PathLike] = (),
                  folders: Iterable[PathLike] = ()) -> None:
    """Refuse outputs that would destroy an input, another output or a special file.

    Call it before any work, so that a refused command costs nothing.

    Parameters
    ----------
    inputs : iterable of path-like
        Every file the command reads (missing ones are ignored here; reading reports them).
    outputs : iterable of path-like
        Every file the command will write.
    folders : iterable of path-like
        Output folders (:func:`check_folder`); the files to be written in them may also be
        listed in ``outputs``.

    Raises
    ------
    TeleprimError
        One line naming both paths: an output that is an input (same inode, or the same path
        once symbolic links and ``..`` are resolved), two outputs on one file, or an output
        that is a directory, FIFO, device, socket or symbolic link.
    """
    owner: dict[tuple, Path] = {}
    for p in inputs:
        for key in _identities(Path(p)):
            owner.setdefault(key, Path(p))
    for d in folders:
        d = check_folder(d)
        for key in _identities(d):
            if key in owner:
                raise OutputError(f"{d}: is the input {owner[key]}; refusing to write over an input")
    written: dict[tuple, Path] = {}
    for out in outputs:
        out = Path(out)
        keys = _identities(out)
        for key in keys:
            if key in owner:
                raise OutputError(f"{out}: is the input {owner[key]}; refusing to write over an input")
            if key in written:
                raise OutputError(f"{out}: is the same file as the output {written[key]}; "
                                    "give each output its own path")
        _check_target(out)
        for key in keys:
            written[key] = out


# --- staging and committing ------------------------------------------------------------------


def _make_dirs(directory: Path) -> list[Path]:
    """Create ``directory`` and its missing parents; return those created, outermost first."""
    missing = []
    d = directory
    while not d.exists():
        missing.append(d)
        if d == d.parent:
            break
        d = d.parent
    created = []
    for d in reversed(missing):
        try:
            d.mkdir()
        except FileExistsError:
            continue
        created.append(d)
    return created


def _remove_dirs(created: Sequence[Path]) -> None:
    for d in reversed(created):
        with contextlib.suppress(OSError):
            d.rmdir()


def _commit(moves: Sequence[tuple[Path, Path]], removals: Sequence[Path], backups: Path | None) -> None:
    """Rename every staged file over its target and remove ``removals``, or nothing at all.

    Replaced and removed files are first kept as hard links (or renamed) under ``backups``
    (default: beside each file), so that a failure half-way puts every file back.
    Call inside :func:`shielded`.
    """
    undo: list[tuple[str, Path, Path | None]] = []  # (what, target, backup)
    created: list[Path] = []

    def backup_of(i: int, target: Path) -> Path:
        base = backups if backups is not None else target.parent
        return base / f".{target.name}.{os.getpid()}-{i}.old.tmp"

    try:
        for i, target in enumerate(removals):
            if not os.path.lexists(target):
                continue
            kept = backup_of(i, target)
            os.rename(target, kept)
            undo.append(("removed", target, kept))
        for i, (src, target) in enumerate(moves, start=len(removals)):
            created += _make_dirs(target.parent)
            b = None
            if os.path.lexists(target):
                b = backup_of(i, target)
                try:
                    os.link(target, b, follow_symlinks=False)
                except OSError:
                    os.rename(target, b)
            # Recorded before the rename: if it fails, the rollback still removes the backup.
            undo.append(("replaced", target, b))
            os.replace(src, target)
    except BaseException as exc:
        for what, target, b in reversed(undo):
            with contextlib.suppress(OSError):
                if b is not None:
                    os.replace(b, target)
                elif what == "replaced":
                    os.unlink(target)
        _remove_dirs(created)
        if not isinstance(exc, OSError):
            raise
        name = exc.filename or (moves[0][1] if moves else "")
        raise OutputError(f"{name}: cannot write ({_reason(exc)}); nothing was changed") from None
    finally:
        for _, _, b in undo:
            if b is not None:
                with contextlib.suppress(OSError):
                    os.unlink(b)


def _temp_beside(path: Path, created: list[Path]) -> tuple[int, str]:
    """A new temporary file ``.NAME.XXXX.tmp`` in ``path``'s folder (created if needed)."""
    directory = path.parent if str(path.parent) else Path(".")
    try:
        created += _make_dirs(directory)
        if path.is_dir():
            raise OutputError(f"{path}: is a directory, cannot write a file there")
        return tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({_reason(exc)})") from None


def _write_fd(fd: int, tmp: str, content: str | bytes | Writer, path: Path) -> None:
    try:
        if callable(content):
            os.close(fd)
            content(Path(tmp))
        else:
            with os.fdopen(fd, "wb") as handle:
                handle.write(content.encode("utf-8") if isinstance(content, str) else bytes(content))
        # mkstemp creates 0600; give the file the permissions a plain open() would.
        os.chmod(tmp, 0o666 & ~_umask())
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({_reason(exc)})") from None


@contextlib.contextmanager
def atomic_open(path: PathLike, mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path``; rename it over ``path`` on success.

    ``path`` is checked first (:func:`check_outputs`: not a directory, special file or
    symbolic link).

    Raises
    ------
    TeleprimError
        If the path is refused, or the directory cannot be created or written.
    """
    path = Path(path)
    check_outputs(outputs=[path])
    created: list[Path] = []
    tmp = None
    try:
        with shielded():
            fd, tmp = _temp_beside(path, created)
        with os.fdopen(fd, mode, newline="" if "b" not in mode else None) as handle:
            yield handle
        os.chmod(tmp, 0o666 & ~_umask())
        with shielded(commit=True):
            _commit([(Path(tmp), path)], [], None)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({_reason(exc)})") from None
    finally:
        with shielded():
            if tmp is not None:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(tmp)
            if not path.exists():
                _remove_dirs(created)


def write_text(path: PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    write_all([(path, text)])


def write_all(outputs: Sequence[tuple[PathLike, str | bytes | Writer]], inputs: Iterable[PathLike] = ()) -> list[Path]:
    """Write several files (text, bytes, or a :data:`Writer` that streams one) so that either
    all of them appear or none does.

    The paths are checked against each other and ``inputs`` (:func:`check_outputs`); every
    temporary file is written completely before the first rename, and the renames run in one
    go with SIGINT/SIGTERM deferred, rolled back if one fails. Folders are created here and
    removed again on failure; so is every temporary file, a writer's too if it raises.

    Raises
    ------
    TeleprimError
        If a path is refused, a folder cannot be created or a file cannot be written.
    """
    paths = [Path(p) for p, _ in outputs]
    check_outputs(inputs, paths)
    staged: list[tuple[Path, Path]] = []
    created: list[Path] = []
    done = False
    try:
        for path, (_, content) in zip(paths, outputs):
            with shielded():
                fd, tmp = _temp_beside(path, created)
                staged.append((Path(tmp), path))
            _write_fd(fd, tmp, content, path)
        with shielded(commit=True):
            _commit(staged, [], None)
            done = True
    finally:
        with shielded():
            for staged_tmp, _ in staged:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(staged_tmp)
            if not done:
                _remove_dirs(created)
    return paths


@contextlib.contextmanager
def staged_folder(outdir: PathLike, inputs: Iterable[PathLike] = (),
                  remove: Iterable[PathLike] = ()) -> Iterator[Path]:
    """Stage a folder of outputs, then move it into place whole.

    Yields an empty temporary folder (``.NAME.XXXX.tmp``, beside ``outdir`` if it does not
    exist yet, inside it otherwise, so the final renames never cross file systems). Write the
    outputs into it, by any means, under the names they should have in ``outdir``. When the
    block ends normally:

    - if ``outdir`` does not exist, the staged folder is renamed to it (one atomic step);
    - otherwise each staged file is renamed over its counterpart in ``outdir`` and the paths
      in ``remove`` are deleted, all in one go with rollback; files of ``outdir`` that are
      neither written nor listed in ``remove`` are left alone.

    If the block raises (or is interrupted), nothing in ``outdir`` changes and the staged
    folder is removed.

    Parameters
    ----------
    outdir : path-like
        The output folder.
    inputs : iterable of path-like
        The command's inputs: no staged file may land on one (:func:`check_outputs`).
    remove : iterable of path-like
        Files of ``outdir`` to delete with the commit (e.g. stale files of an older output).

    Raises
    ------
    TeleprimError
        If ``outdir`` is refused (:func:`check_folder`), a staged file would replace an input
        or a special file, or a file cannot be written.
    """
    outdir = check_folder(outdir)
    inputs = list(inputs)
    removals = [Path(p) for p in remove]
    exists = outdir.is_dir()
    created: list[Path] = []
    stage = None
    done = False
    try:
        with shielded():
            try:
                created += _make_dirs(outdir if exists else outdir.parent)
                stage = Path(tempfile.mkdtemp(prefix=f".{outdir.name or 'out'}.", suffix=".tmp",
                                              dir=outdir if exists else (outdir.parent if str(outdir.parent) else ".")))
            except OSError as exc:
                raise OutputError(f"{outdir}: cannot write ({_reason(exc)})") from None
        new = stage / "new"
        new.mkdir()
        _state["nest"] += 1
        try:
            yield new
        finally:
            _state["nest"] -= 1
        staged = sorted(p for p in new.rglob("*") if not p.is_dir())
        moves = [(p, outdir / p.relative_to(new)) for p in staged]
        check_outputs(inputs, [t for _, t in moves])
        with shielded(commit=True):
            if not exists:
                try:
                    os.rename(new, outdir)
                except OSError as exc:
                    raise OutputError(f"{outdir}: cannot write ({_reason(exc)})") from None
            else:
                _commit(moves, removals, stage)
            done = True
    except OSError as exc:
        raise OutputError(f"{exc.filename or outdir}: cannot write ({_reason(exc)})") from None
    finally:
        with shielded():
            if stage is not None:
                shutil.rmtree(stage, ignore_errors=True)
            if not done:
                _remove_dirs(created)


def write_folder(outdir: PathLike, files: Sequence[tuple[PathLike, str | bytes]],
                 inputs: Iterable[PathLike] = (), remove: Iterable[PathLike] = ()) -> list[Path]:
    """Write ``files`` (paths under ``outdir``, or relative to it) all-or-nothing
    (:func:`staged_folder`).

    Returns
    -------
    list of Path
        The files' final paths.
    """
    outdir = Path(outdir)
    rel = []
    for p, _ in files:
        p = Path(p)
        if p.is_absolute() or p.parts[: len(outdir.parts)] == outdir.parts:
            try:
                p = p.relative_to(outdir)
            except ValueError:
                raise ValueError(f"{p} is not under {outdir}") from None
        if ".." in p.parts or not p.parts:
            raise ValueError(f"{p}: not a file name under {outdir}")
        rel.append(p)
    with staged_folder(outdir, inputs, remove) as stage:
        for p, (_, content) in zip(rel, files):
            target = stage / p
            target.parent.mkdir(parents=True, exist_ok=True)
            data = content.encode("utf-8") if isinstance(content, str) else bytes(content)
            try:
                target.write_bytes(data)
            except OSError as exc:
                raise OutputError(f"{outdir / p}: cannot write ({_reason(exc)})") from None
    return [outdir / p for p in rel]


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
