"""Atomic file writing: every output file of tiltcal is written here and nowhere else.

A file is written to a temporary file beside its destination and renamed over it, so a reader (or
a kill, or a full disk) never sees half a file, and the temporary file is removed on every error
(``KeyboardInterrupt`` and the CLI's signal exceptions included). The result gets the mode
``open()`` would give a new file (``0666`` less the umask).

Nothing is destroyed:

* :func:`check_outputs` refuses, before a command does any work, an output that is one of its
  inputs (or another of its outputs), a folder, or an empty path;
* a destination that exists must be a regular file: a device, a FIFO or a socket is never replaced,
  and a symbolic link is followed (the file it points to is replaced, the link is kept);
* :func:`output_dir` creates an output folder and removes it again if the command fails and the
  folder is still empty;
* :func:`output_files` writes the files of one folder so that they appear together, in the order
  given, once all are written: a failure or a kill leaves the previous files as they were.

Every error is an ``OSError`` naming the user's path, never a temporary one; :func:`os_error_text`
is its one-line text.
"""

from __future__ import annotations

import errno
import json
import os
import secrets
import shutil
import stat
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np

__all__ = [
    "UnsafeOutputError",
    "file_identities",
    "same_file_in",
    "check_outputs",
    "destination",
    "create_folder",
    "output_dir",
    "output_files",
    "atomic_path",
    "write_text",
    "write_json",
    "write_with",
    "finite_or_null",
    "file_mode",
    "os_error_text",
]


class UnsafeOutputError(OSError):
    """An output path refused because writing it would destroy data or is not a file name."""


def os_error_text(exc: OSError) -> str:
    """``"<file>: <reason>"`` of an ``OSError``, or the reason alone when it names no file."""
    reason = exc.strerror or str(exc)
    return f"{exc.filename}: {reason}" if exc.filename else reason


def file_mode() -> int:
    """``0666`` less the process umask: the mode ``open()`` would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def destination(path: str | os.PathLike) -> Path:
    """The file that writing ``path`` replaces: ``path``, or the file a symbolic link ``path`` points to.

    Raises
    ------
    UnsafeOutputError
        When ``path`` is empty, names a folder (``.``, ``..``, a trailing separator, an existing
        folder), or exists and is not a regular file (a device, a FIFO, a socket).
    """
    name = os.fspath(path)
    if not name:
        raise UnsafeOutputError(errno.EINVAL, "the output path is empty")
    if os.path.basename(name) in ("", ".", ".."):
        raise UnsafeOutputError(errno.EISDIR, "names a folder: give a file name", name)
    target = Path(os.path.realpath(name)) if os.path.islink(name) else Path(name)
    try:
        mode = target.stat().st_mode
    except (FileNotFoundError, NotADirectoryError):
        return target  # a new file (a missing folder is reported when the file is written)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, name) from None
    if stat.S_ISDIR(mode):
        raise UnsafeOutputError(errno.EISDIR, "is a folder: give a file name", name)
    if not stat.S_ISREG(mode):
        raise UnsafeOutputError(
            errno.EEXIST, "exists and is not a regular file (a device, pipe or socket): refusing to replace it", name
        )
    return target


def file_identities(path: str | os.PathLike) -> list[tuple]:
    """What makes two paths one file: the resolved path, and ``(device, inode)`` when it exists.

    Two paths share an identity when writing one would replace the other: symbolic and hard links and
    other spellings of one file. Use :func:`same_file_in` to look a path up among others' identities.
    """
    keys = [("path", os.path.realpath(path))]
    try:
        st = os.stat(path)
        keys.append(("inode", st.st_dev, st.st_ino))
    except OSError:
        pass
    return keys


def same_file_in(path: str | os.PathLike, identities: dict[tuple, object]):
    """The value of ``identities`` (identity -> anything) that ``path`` is the same file as, or None."""
    return next((identities[k] for k in file_identities(path) if k in identities), None)


def check_outputs(
    outputs: Iterable[str | os.PathLike], inputs: Iterable[str | os.PathLike] = (), folders: str = "exist"
) -> None:
    """Refuse output paths that would destroy data; call it before a command does any work.

    Linear in the number of paths (one ``stat`` each), so a command with thousands of files can use it.

    Parameters
    ----------
    outputs : paths
        Every file the command will write (for a folder output, the files it writes in it).
    inputs : paths
        Every file the command reads.
    folders : ``"exist"`` (default: each output's folder must exist, so a long run never ends in
        "no such folder") or ``"created"`` (the command creates them: a folder output).

    Raises
    ------
    UnsafeOutputError
        Naming the first output that :func:`destination` refuses, that is one of ``inputs`` or an
        earlier output: the same resolved path, or the same device and inode when both exist (a
        symbolic or hard link, another spelling of the path).
    """
    seen_in: dict[tuple, str] = {}
    for src in map(os.fspath, inputs):
        for key in file_identities(src):
            seen_in.setdefault(key, src)
    seen_out: dict[tuple, str] = {}
    for out in map(os.fspath, outputs):
        destination(out)
        parent = os.path.dirname(out) or "."
        if folders == "exist" and not os.path.isdir(parent):
            raise FileNotFoundError(errno.ENOENT, "the output folder does not exist", out)
        keys = file_identities(out)
        src = next((seen_in[k] for k in keys if k in seen_in), None)
        if src is not None:
            what = "is also an input" if src == out else f"is the input {src} (the same file)"
            raise UnsafeOutputError(errno.EEXIST, f"{what}: refusing to overwrite it", out)
        other = next((seen_out[k] for k in keys if k in seen_out), None)
        if other is not None:
            what = "is given twice" if other == out else f"is the same file as {other}"
            raise UnsafeOutputError(errno.EEXIST, f"{what}: give different output files", out)
        seen_out.update(dict.fromkeys(keys, out))


def create_folder(path: str | os.PathLike) -> list[Path]:
    """Create the folder ``path`` and its parents; the folders created, outermost first.

    Raises
    ------
    OSError
        Naming ``path``: it is empty, or it cannot be created (a file of that name, permissions...).
    """
    out = Path(path)
    if not os.fspath(path):
        raise UnsafeOutputError(errno.EINVAL, "the output path is empty")
    missing = [p for p in (out, *out.parents) if not os.path.lexists(p)]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(exc.errno, f"cannot create the output folder: {exc.strerror or exc}", str(out)) from None
    return missing[::-1]


# What the running command has created and would remove if it failed, in creation order: the last resort
# of a process that must exit at once (the CLI's give-up timer after a signal, remove_pending). The one
# process-wide record tiltcal keeps; every block adds its own entries and removes them when it ends.
_PENDING: list[tuple[str, Path]] = []


def _pending(kind: str, path) -> tuple[str, Path]:
    entry = (kind, Path(path))
    _PENDING.append(entry)
    return entry


def _done(entry: tuple[str, Path]) -> None:
    if entry in _PENDING:
        _PENDING.remove(entry)


def remove_pending() -> None:
    """Remove what running blocks created (staging folders, temporary files, new empty folders), newest first.

    For a process about to exit without unwinding (``os._exit``); errors are ignored.
    """
    for kind, path in reversed(list(_PENDING)):
        try:
            if kind == "tree":
                shutil.rmtree(path, ignore_errors=True)
            elif kind == "file":
                path.unlink(missing_ok=True)
            else:
                path.rmdir()  # an empty folder the command created
        except OSError:
            pass
    _PENDING.clear()


@contextmanager
def output_dir(path: str | os.PathLike) -> Iterator[Path]:
    """The output folder ``path``, created (with its parents) for the block.

    When the block fails (any exception, ``KeyboardInterrupt`` included), the folders created here
    are removed again, innermost first, as long as they are empty: a failed command leaves no
    empty folder behind. Raises ``OSError`` as :func:`create_folder`.
    """
    created = create_folder(path)
    entries = [_pending("folder", f) for f in created]
    try:
        yield Path(path)
    except BaseException:
        _finish(lambda: _remove_empty(created[::-1]))
        raise
    finally:
        for entry in entries:
            _done(entry)


def _remove_empty(folders: list[Path]) -> None:
    """Remove ``folders`` in order while they are empty; the first that is not ends it."""
    for folder in folders:
        if not os.path.lexists(folder):  # gone already (a clean-up run again after a signal)
            continue
        try:
            folder.rmdir()
        except OSError:  # not empty: keep it and its parents
            return


def _unique_path(folder: Path, prefix: str, suffix: str) -> Path:
    """A new name in ``folder`` (not created): chosen before the file or folder is made, so a clean-up knows it."""
    return Path(folder) / f"{prefix}{secrets.token_hex(8)}{suffix}"


def _finish(clean_up: Callable[[], object]) -> None:
    """Run ``clean_up`` (which can be run again) to its end, though a signal interrupts it; then raise that signal.

    The CLI turns SIGINT, SIGTERM and SIGHUP into exceptions, raised wherever the program is, a second
    one included while the first unwinds the command: without this a clean-up cut short leaves a
    staging folder or a temporary file behind.
    """
    pending: BaseException | None = None
    while True:
        try:
            clean_up()
            break
        except BaseException as exc:  # a signal's exception: finish, then raise it
            pending = exc
    if pending is not None:
        raise pending


@contextmanager
def output_files(folder: str | os.PathLike, names: Sequence[str]) -> Iterator[Path]:
    """A hidden staging folder for the files ``names`` of the output folder ``folder``.

    The block writes each ``stage / name`` (``names`` may be a list that the block fills as it writes,
    when the files are known only then). When it succeeds, each replaces ``folder / name``
    atomically, in the order of ``names`` (put an index page last: it never shows files that are
    not there yet); when it fails, nothing in ``folder`` has changed. ``folder`` is created as by
    :func:`output_dir` (and removed again on failure if it was created and is empty); the staging
    folder is removed on every exit. Errors name ``folder / name``, never the staging folder.
    """
    with output_dir(folder) as out:
        stage = _unique_path(out, ".tiltcal.", ".tmp")  # named first: a signal during mkdir cannot lose it
        entry = _pending("tree", stage)
        try:
            try:
                stage.mkdir(mode=0o700)
            except OSError as exc:
                raise OSError(exc.errno, exc.strerror, str(out)) from None
            yield stage
            for name in names:  # every destination is checked before the first is replaced
                destination(out / name)
            for name in names:
                with atomic_path(out / name) as tmp:
                    shutil.move(stage / name, tmp)  # a rename (a copy when a link leads elsewhere)
        except OSError as exc:
            if exc.filename and Path(exc.filename).parent != stage:
                raise
            where = out / Path(exc.filename).name if exc.filename else out
            raise OSError(exc.errno, exc.strerror or str(exc), str(where)) from None
        finally:
            try:
                _finish(lambda: shutil.rmtree(stage, ignore_errors=True))
            finally:
                _done(entry)


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """A temporary path beside ``path``'s :func:`destination` (same suffix) that replaces it when the block succeeds.

    The block writes the temporary file by name (``cv2.imwrite``, ``savefig``, ``cv2.FileStorage``...).
    On any exception, ``KeyboardInterrupt`` included, the temporary file is removed and the
    destination is untouched. A symbolic link is kept and the file it points to replaced.

    Raises
    ------
    UnsafeOutputError
        When :func:`destination` refuses ``path`` (nothing is written).
    OSError
        Naming ``path`` (``FileNotFoundError`` when its folder does not exist), never the temporary file.
    """
    dest = destination(path)
    if not dest.parent.is_dir():
        raise FileNotFoundError(errno.ENOENT, "the output folder does not exist", str(dest))
    tmp = str(_unique_path(dest.parent, f".{dest.name}.", f".tmp{dest.suffix}"))  # named first, as in output_files
    entry = _pending("file", tmp)
    try:
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        yield tmp
        os.chmod(tmp, file_mode())  # mkstemp makes 0600; a result is as readable as any other file
        os.replace(tmp, dest)
    except OSError as exc:
        _finish(lambda: Path(tmp).unlink(missing_ok=True))
        # name the destination, never the temporary file, in the message the user sees
        raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
    except BaseException:
        _finish(lambda: Path(tmp).unlink(missing_ok=True))
        raise
    finally:
        _done(entry)


def write_with(path: str | os.PathLike, writer: Callable[[str], object]) -> None:
    """``writer(tmp)`` writes the file by name; the result replaces ``path`` atomically."""
    with atomic_path(path) as tmp:
        writer(tmp)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)


def finite_or_null(obj):
    """``obj`` with every non-finite float replaced by None (JSON ``null``): JSON has no NaN."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_null(v) for v in obj]
    return obj


def write_json(path: str | os.PathLike, obj) -> None:
    """Write ``obj`` as indented JSON, atomically; NaN and infinities become ``null`` (strict JSON)."""
    write_text(path, json.dumps(finite_or_null(obj), indent=2, allow_nan=False) + "\n")
