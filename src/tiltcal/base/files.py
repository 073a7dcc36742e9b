"""Reading input files safely: regular files and pipes only, bounded sizes, JSON documents, CSV
manifests, plain decimals; small tables written as CSV or Markdown; output folders created."""

from __future__ import annotations

import csv
import io
import json
import os
import stat
from pathlib import Path

from tiltcal.base.atomic import create_folder, os_error_text
from tiltcal.base.errors import InputError, shorten

__all__ = [
    "MAX_MANIFEST_BYTES",
    "DECIMAL_CHARS",
    "check_input_file",
    "read_input_bytes",
    "read_json_document",
    "is_decimal",
    "read_csv_table",
    "read_manifest_rows",
    "make_output_dir",
    "rows_to_csv",
    "rows_to_markdown",
]


MAX_MANIFEST_BYTES = 16 << 20


# what float() accepts beyond plain decimals is made of other characters: '_', letters, non-ASCII
DECIMAL_CHARS = "0123456789+-.eE \t"


_NOT_DECIMAL = str.maketrans("", "", DECIMAL_CHARS)




_FILE_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a pipe"),
    (stat.S_ISSOCK, "a socket"),
)


def check_input_file(path: Path, *, pipes: bool = False) -> None:
    """Refuse, without opening it, a path that is not a regular file (nor, with ``pipes``, a pipe).

    ``os.stat`` never blocks, so a FIFO or a device (``/dev/zero``) is refused before anything reads it.

    Raises
    ------
    InputError
        ``<path>: cannot read: <reason>`` (missing, unreadable, a folder, a device...).
    """
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError) as exc:  # ValueError: a NUL in the path
        raise InputError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    if stat.S_ISREG(mode) or (pipes and stat.S_ISFIFO(mode)):
        return
    kind = next((name for test, name in _FILE_KINDS if test(mode)), "a special file")
    raise InputError(f"{path}: cannot read: {kind}, not a file")


def read_input_bytes(path: str | os.PathLike, limit: int, what: str, *, pipes: bool = False) -> bytes:
    """The bytes of an input file of at most ``limit`` bytes (never more are read).

    Parameters
    ----------
    path : str or os.PathLike
        The file; a folder or a device is refused before it is opened (:func:`check_input_file`).
    limit : int
        The largest size accepted, bytes.
    what : str
        What the file should be, for the message (``"a calibration file"``).
    pipes : bool
        Whether a pipe is accepted (read until its writer closes it); otherwise it is refused unopened.

    Returns
    -------
    bytes
        The whole file.

    Raises
    ------
    InputError
        One line naming the file: missing, unreadable, not a file, or larger than ``limit``.
    """
    p = Path(path)
    check_input_file(p, pipes=pipes)
    try:
        with open(p, "rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise InputError(f"{p}: larger than {limit >> 20} MiB, too large for {what}")
    return data


def read_json_document(path: str | os.PathLike, limit: int, what: str, kind: str, from_dict):
    """``from_dict(document)`` of a JSON file of at most ``limit`` bytes; one :class:`InputError` line otherwise.

    ``what`` names the file for a size refusal (``"a calibration file"``), ``kind`` the document for a
    bad one (``"tiltcal calibration"``): ``<path>: not a JSON file (...)``, ``<path>: not a <kind>
    (missing key ...)`` or ``(<reason>)`` for the ``KeyError``, ``TypeError``, ``ValueError`` of ``from_dict``.
    """
    p = Path(path)
    data = read_input_bytes(p, limit, what)
    try:
        doc = json.loads(data.decode("utf-8"))
    except RecursionError:
        raise InputError(f"{p}: not a JSON file (nested too deeply)") from None
    except ValueError as exc:  # not UTF-8, not JSON, or an integer of more than 4300 digits
        raise InputError(f"{p}: not a JSON file ({shorten(exc, 200)})") from None
    try:
        return from_dict(doc)
    except KeyError as exc:
        raise InputError(f"{p}: not a {kind} (missing key {exc})") from None
    except (TypeError, ValueError, OverflowError) as exc:
        raise InputError(f"{p}: not a {kind} ({shorten(exc, 200)})") from None


def is_decimal(s: str) -> bool:
    """Whether ``s`` is a plain decimal number (``float`` would also take ``1_0``, ``inf``, ``١``...)."""
    if s.translate(_NOT_DECIMAL):
        return False
    try:
        float(s)
        return True
    except ValueError:
        return False


def rows_to_csv(rows: list[dict], columns=None) -> str:
    """CSV text of ``rows`` (dicts) with the header ``columns`` (default: the first row's keys).

    Keys a row lacks are written empty; the one CSV writer of tables (summaries, experiment tables).
    """
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns or rows[0]), restval="", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def rows_to_markdown(rows: list[dict]) -> str:
    """A Markdown table of ``rows`` (dicts with the same keys); floats to 4 significant digits."""
    keys = list(rows[0])
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    return "\n".join(lines + ["| " + " | ".join(fmt(r[k]) for k in keys) + " |" for r in rows])


def read_csv_table(
    path: str | os.PathLike, limit: int, what: str, *, pipes: bool = False
) -> tuple[list[str], list[list[str]]]:
    """The header (names stripped) and the rows of a small CSV file read whole.

    UTF-8 (a byte-order mark, as Excel writes, is skipped); blank lines and lines whose first field
    starts with ``#`` are dropped, so rows are numbered from 1 after the header, comments not counted.
    A header separated by ``;`` or tabs, or with an empty column name (a trailing comma), is refused
    with a hint.

    Parameters
    ----------
    path : str or os.PathLike
        The file: a regular file, or with ``pipes`` a pipe too.
    limit : int
        Its largest size in bytes.
    what : str
        What it is, for the message of a file too large (``"a manifest"``).

    Raises
    ------
    InputError
        One line naming the file.
    """
    p = Path(path)
    try:
        text = read_input_bytes(p, limit, what, pipes=pipes).decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a UTF-8 text file") from None
    try:
        rows = [r for r in csv.reader(io.StringIO(text, newline="")) if any(c.strip() for c in r)]
        rows = [r for r in rows if not r[0].lstrip().startswith("#")]
    except csv.Error as exc:
        raise InputError(f"{p}: malformed CSV: {exc}") from None
    if not rows:
        raise InputError(f"{p}: empty file (expected a header line)")
    header = [h.strip() for h in rows[0]]
    for sep, name in ((";", "';'"), ("\t", "tabs")):
        if len(header) == 1 and sep in header[0]:
            raise InputError(f"{p}: the columns are separated by {name}: save the file with commas")
    if "" in header:
        raise InputError(f"{p}: an empty column name in the header (a trailing comma?)")
    return header, rows[1:]


def read_manifest_rows(path, columns: tuple[str, ...]) -> list[dict[str, str]]:
    """Rows of a CSV manifest whose header names exactly ``columns`` (any order), values stripped.

    Read by :func:`read_csv_table` (a regular file or a pipe of at most ``MAX_MANIFEST_BYTES``). The
    first of ``columns`` names a file relative to the manifest's folder: a path listed twice is an
    error naming both rows (numbered from 1 like the rows returned). A row with fewer fields than the
    header has its missing values empty; fields beyond the header's are ignored.
    """
    p = Path(path)
    header, table = read_csv_table(p, MAX_MANIFEST_BYTES, "a manifest", pipes=True)
    if sorted(header) != sorted(columns):
        raise InputError(f"{p}: the manifest header must be {','.join(columns)}")
    rows = [{k: (r[j].strip() if j < len(r) else "") for j, k in enumerate(header)} for r in table]
    _refuse_repeated_files(p, rows, columns[0])
    return rows


def _refuse_repeated_files(p: Path, rows: list[dict[str, str]], column: str) -> None:
    """Each non-empty ``column`` (a path relative to the manifest's folder) names a different file."""
    seen: dict[str, int] = {}
    for i, row in enumerate(rows, start=1):
        if row[column]:
            first = seen.setdefault(os.path.normpath(os.path.join(p.parent, row[column])), i)
            if first != i:
                raise InputError(f"{p}: manifest rows {first} and {i} both list {shorten(row[column])!r}")


def make_output_dir(path) -> Path:
    """Create an output folder (and its parents); a one-line :class:`InputError` if it cannot be.

    A command that may still fail afterwards should use :func:`tiltcal.base.atomic.output_dir` (or
    :func:`tiltcal.base.atomic.output_files`) instead: it removes the folder again if it created it and
    the command leaves it empty.
    """
    try:
        create_folder(path)
    except OSError as exc:
        raise InputError(os_error_text(exc)) from None
    return Path(path)

