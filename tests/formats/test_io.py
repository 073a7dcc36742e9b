"""The points CSV reader and the atomic writer."""

from pathlib import Path

import numpy as np
import pytest

import tiltcal.formats.points_csv
from tiltcal.base.atomic import write_text as write_atomic
from tiltcal.base.errors import InputError
from tiltcal.base.files import read_manifest_rows
from tiltcal.formats.points_csv import read_points_csv


def test_views_numbered_in_order_of_first_appearance(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("# comment\nu,v,view,X,Y,Z\n1,2,zeta,0,0,0\n\n3,4,alpha,1,0,0\n5,6, zeta ,0,1,0\n7,8,alpha,0,0,1\n")
    pts = read_points_csv(p)
    assert pts.view_ids == ("zeta", "alpha")
    assert pts.view.tolist() == [0, 1, 0, 1]
    assert np.array_equal(pts.pixels, [[1, 2], [3, 4], [5, 6], [7, 8]])
    assert np.array_equal(pts.points_w[:, 0], [0, 1, 0, 0])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("view,X,Y,Z,u,v\na,1,2,3,4\n", "data row 1 has 5 fields"),
        ("view,X,Y,Z,u,v\na,1,2,3,4,5\na,1,x,3,4,5\n", "data row 2: 'x' is not a number"),
        ("view,X,Y,Z,u,v\n,1,2,3,4,5\na,1,2,3,4,6\n", "empty view label"),
        ("view,X,Y,Z,u,w\na,1,2,3,4,5\n", "header must name"),
    ],
)
def test_reader_errors_name_the_row(tmp_path, text, match):
    p = tmp_path / "p.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=match):
        read_points_csv(p)


def test_write_atomic_leaves_no_partial_file(tmp_path):
    target = tmp_path / "out.json"
    write_atomic(target, "first")

    with pytest.raises(TypeError):
        write_atomic(target, 12345)  # not text: the write fails half-way
    assert target.read_text() == "first"
    assert [f.name for f in tmp_path.iterdir()] == ["out.json"]


def test_written_files_have_the_usual_permissions(tmp_path):
    import os

    target = tmp_path / "x.json"
    write_atomic(target, "{}")
    mask = os.umask(0)
    os.umask(mask)
    assert (target.stat().st_mode & 0o777) == (0o666 & ~mask)


ROWS = ("a", "0", "0", "0", "1", "2"), ("a", "10", "0", "0", "3", "4"), ("b", "0", "10", "5", "5.5", "6")


def _csv(header, rows=ROWS, sep=","):
    return "\n".join(sep.join(r) for r in (header, *rows)) + "\n"


def _same(a, b):
    assert a.view_ids == b.view_ids
    for name in ("view", "points_w", "pixels"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_a_utf8_byte_order_mark_is_skipped(tmp_path):
    plain, bom = tmp_path / "plain.csv", tmp_path / "bom.csv"
    plain.write_text(_csv(("view", "X", "Y", "Z", "u", "v")), encoding="utf-8")
    bom.write_text(_csv(("view", "X", "Y", "Z", "u", "v")), encoding="utf-8-sig")
    assert bom.read_bytes().startswith(b"\xef\xbb\xbf")
    _same(read_points_csv(bom), read_points_csv(plain))


@pytest.mark.parametrize("where", ["before", "between", "after", "everywhere"])
def test_extra_columns_are_ignored(tmp_path, where):
    cols = ["view", "X", "Y", "Z", "u", "v"]
    at = {"before": [0], "between": [3], "after": [6], "everywhere": [6, 3, 0]}[where]
    header, rows = list(cols), [list(r) for r in ROWS]
    for k, i in enumerate(at):
        header.insert(i, f"note{k}")
        for j, r in enumerate(rows):
            r.insert(i, ["x", "", "not a number", "nan"][(j + k) % 4])  # values are never read
    plain, extra = tmp_path / "plain.csv", tmp_path / "extra.csv"
    plain.write_text(_csv(cols))
    extra.write_text(_csv(header, rows))
    _same(read_points_csv(extra), read_points_csv(plain))


def test_columns_in_any_order_with_extra_columns(tmp_path):
    order = ["u", "id", "Z", "view", "v", "X", "comment", "Y"]
    rows = [dict(zip(["view", "X", "Y", "Z", "u", "v"], r), id=str(i), comment="c") for i, r in enumerate(ROWS)]
    plain, mixed = tmp_path / "plain.csv", tmp_path / "mixed.csv"
    plain.write_text(_csv(("view", "X", "Y", "Z", "u", "v")))
    mixed.write_text(_csv(order, [[r[c] for c in order] for r in rows]))
    _same(read_points_csv(mixed), read_points_csv(plain))


@pytest.mark.parametrize(("sep", "name"), [(";", "';'"), ("\t", "tabs")])
def test_semicolon_and_tab_files_get_a_hint(tmp_path, sep, name):
    p = tmp_path / "p.csv"
    p.write_text(_csv(("view", "X", "Y", "Z", "u", "v"), sep=sep), encoding="utf-8-sig")
    with pytest.raises(InputError) as err:
        read_points_csv(p)
    msg = str(err.value)
    assert msg.startswith(f"{p}: the header is separated by {name} ")
    assert "comma-separated" in msg and "view,X,Y,Z,u,v" in msg and "\n" not in msg


@pytest.mark.parametrize("dup", ["X", "view", "v"])
def test_a_duplicated_column_is_an_error_naming_it(tmp_path, dup):
    p = tmp_path / "p.csv"
    header = ["view", "X", "Y", "Z", "u", "v", dup]
    p.write_text(_csv(header, [(*r, "1") for r in ROWS]))
    with pytest.raises(InputError, match=f"the column '{dup}' appears 2 times"):
        read_points_csv(p)


def test_duplicated_extra_columns_are_ignored(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text(_csv(["view", "X", "Y", "Z", "u", "v", "", ""], [(*r, "", "") for r in ROWS]))
    assert len(read_points_csv(p).pixels) == 3


@pytest.mark.parametrize(("row", "fields"), [("a,1,2,3,4,5,note", 7), ("a,1,2,3,4", 5), ("a,1,2,3,4,5,x,y,z", 9)])
def test_row_length_is_the_headers_with_extra_columns(tmp_path, row, fields):
    p = tmp_path / "p.csv"
    p.write_text(f"view,X,Y,Z,u,v,note,tag\na,1,2,3,4,5,x,y\n{row}\n")
    with pytest.raises(InputError, match=f"data row 2 has {fields} fields, expected 8$"):
        read_points_csv(p)


def test_values_are_checked_in_their_own_columns_with_extra_columns(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("note,view,X,Y,Z,u,v\nok,a,1,2,3,4,5\nfine,a,1,2,3,oops,5\n")
    with pytest.raises(InputError, match="data row 2: 'oops' is not a number"):
        read_points_csv(p)


def test_row_numbers_count_across_chunks(tmp_path, monkeypatch):
    import tiltcal.formats.points_csv

    monkeypatch.setattr(tiltcal.formats.points_csv, "CHUNK_ROWS", 2)
    p = tmp_path / "p.csv"
    p.write_text("extra,view,X,Y,Z,u,v\n" + "".join(f"e,a,{i},0,0,1,2\n" for i in range(4)) + "e,a,1,2\n")
    with pytest.raises(InputError, match="data row 5 has 4 fields, expected 7"):
        read_points_csv(p)


@pytest.mark.parametrize(("cap", "value"), [("CHUNK_ROWS", 2), ("CHUNK_CHARS", 10)])
def test_labels_and_rows_are_the_same_across_chunks(tmp_path, monkeypatch, cap, value):
    import tiltcal.formats.points_csv

    p = tmp_path / "p.csv"
    rows = ["zeta,0,0,0,1,2", "# c", "alpha,1,0,0,3,4", "zeta,0,1,0,5,6", "beta,0,0,1,7,8", "alpha,1,1,1,9,9"]
    p.write_text("\n".join(["view,X,Y,Z,u,v", *rows]) + "\n")
    whole = read_points_csv(p)
    monkeypatch.setattr(tiltcal.formats.points_csv, cap, value)
    _same(read_points_csv(p), whole)
    assert whole.view_ids == ("zeta", "alpha", "beta") and whole.view.tolist() == [0, 1, 0, 2, 1]
    p.write_text(p.read_text() + 'gamma,1,2,3,4,"5\n')
    with pytest.raises(InputError, match="data row 6: a quoted field is not closed on its line$"):
        read_points_csv(p)


def test_manifest_accepts_a_byte_order_mark(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("image,view,z_mm\na.png, v0 ,0\n", encoding="utf-8-sig")
    assert read_manifest_rows(p, ("image", "view", "z_mm")) == [{"image": "a.png", "view": "v0", "z_mm": "0"}]


# --- hostile input: bounded memory, one-line messages (issue 9) ---------------------------------

LIMITED_READ = """
import resource, sys
from tiltcal.base.errors import InputError
from tiltcal.formats.points_csv import read_points_csv
size = int(next(line for line in open("/proc/self/status") if line.startswith("VmSize")).split()[1]) * 1024
limit = size + int(sys.argv[2]) * 2**20
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
try:
    print("read", len(read_points_csv(sys.argv[1]).view))
except InputError as exc:
    print(exc)
"""


def _read_with_memory_limit(path, extra_mb: int) -> str:
    """``read_points_csv`` in a fresh process allowed ``extra_mb`` MB beyond its address space after import."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-c", LIMITED_READ, str(path), str(extra_mb)], capture_output=True, text=True, env=env
    )
    assert proc.returncode == 0 and not proc.stderr, proc.stderr[-2000:]
    return proc.stdout.strip()


def test_a_line_without_end_is_refused_without_reading_it(tmp_path):
    p = tmp_path / "p.csv"
    with p.open("w") as fh:  # 256 MB of NULs without a newline (sparse: no disk space)
        fh.write("view,X,Y,Z,u,v\n")
        fh.truncate(2**28)
    assert _read_with_memory_limit(p, 150) == f"{p}: line 2 is longer than 65536 characters"
    p.write_text("view,X,Y,Z,u,v\n# a comment\n" + "1" * 70_000)
    with pytest.raises(InputError, match="line 3 is longer than 65536 characters$"):
        read_points_csv(p)


def test_a_huge_label_is_refused_and_labels_cost_no_fixed_width_array(tmp_path):
    # a 130,000-character label once made numpy allocate 19 GiB (a <U130000 array of every row)
    p = tmp_path / "p.csv"
    p.write_text(
        "view,X,Y,Z,u,v\n" + "L" * 130_000 + ",0,0,0,1,2\n" + "".join(f"a,{i},1,2,3,4\n" for i in range(40_000))
    )
    assert _read_with_memory_limit(p, 150) == f"{p}: line 2 is longer than 65536 characters"
    p.write_text("view,X,Y,Z,u,v\na,1,2,3,4,5\n" + "L" * 300 + ",0,0,0,1,2\n")
    with pytest.raises(InputError, match="data row 2: the view label has 300 characters, at most 256$"):
        read_points_csv(p)
    # the longest label allowed and 100,000 rows: a <U256 array of them alone would be 100 MB
    p.write_text("view,X,Y,Z,u,v\n" + "L" * 256 + ",0,0,0,1,2\n" + "".join(f"a,{i},1,2,3,4\n" for i in range(100_000)))
    assert _read_with_memory_limit(p, 80) == "read 100001"


@pytest.mark.parametrize("value", ["1_0", "infinity", "Infinity", "nan", "१२", "0x10", "1e", "--1", "\u20031"])
def test_numbers_are_plain_ascii_decimals(tmp_path, value):
    p = tmp_path / "p.csv"
    p.write_text(f"view,X,Y,Z,u,v\na,1,2,3,4,5\na,1,{value},3,4,5\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"data row 2: '.*' is not a number$"):
        read_points_csv(p)


def test_decimal_forms_and_spaces_around_numbers_are_read(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("view,X,Y,Z,u,v\na, 1 ,+.5,5.,-2E+2,\t7\t\nb,0,0,0,1e-3,0\n")
    pts = read_points_csv(p)
    assert pts.points_w[0].tolist() == [1, 0.5, 5] and pts.pixels.tolist() == [[-200, 7], [0.001, 0]]


def test_a_trailing_comma_on_data_rows_is_an_empty_field(tmp_path):
    plain, trailing = tmp_path / "plain.csv", tmp_path / "trailing.csv"
    plain.write_text(_csv(("view", "X", "Y", "Z", "u", "v")))
    trailing.write_text(_csv(("view", "X", "Y", "Z", "u", "v"), [(*r, "") for r in ROWS[:2]] + [(*ROWS[2], " ")]))
    _same(read_points_csv(trailing), read_points_csv(plain))
    trailing.write_text("view,X,Y,Z,u,v\na,1,2,3,4,5,x\n")
    with pytest.raises(InputError, match="data row 1 has 7 fields, expected 6$"):
        read_points_csv(trailing)


@pytest.mark.parametrize(
    ("text", "row"),
    [
        ('view,X,Y,Z,u,v\na,1,2,3,4,5\n"b\n# c\n",1,2,3,4,5\n', "data row 2"),
        ('view,X,Y,Z,u,v\na,1,2,3,4,5\na,1,2,3,4,"5', "data row 2"),  # the last line of the file
        ('"view,X,Y,Z,u,v\na,1,2,3,4,5\n', "the header"),
    ],
)
def test_a_quoted_field_may_not_run_on_to_the_next_line(tmp_path, text, row):
    p = tmp_path / "p.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=f"{row}: a quoted field is not closed on its line$"):
        read_points_csv(p)


def test_a_folder_or_device_is_refused_unopened_and_a_pipe_is_read(tmp_path):
    import os
    import threading

    for path, kind in ((tmp_path, "a folder"), (Path("/dev/zero"), "a character device")):
        with pytest.raises(InputError, match=f"^{path}: cannot read: {kind}, not a file$"):
            read_points_csv(path)
    fifo = tmp_path / "points.fifo"
    os.mkfifo(fifo)
    writer = threading.Thread(target=lambda: fifo.write_text(_csv(("view", "X", "Y", "Z", "u", "v"))))
    writer.start()
    pts = read_points_csv(fifo)
    writer.join()
    assert pts.view_ids == ("a", "b") and len(pts.pixels) == 3


def test_a_long_header_is_shortened_in_the_message(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("view,X,Y,Z,u," + "w" * 60_000 + "\na,1,2,3,4,5\n")
    with pytest.raises(InputError, match="header must name") as err:
        read_points_csv(p)
    assert len(str(err.value)) < len(str(p)) + 200 and "…" in str(err.value)


def test_labels_that_need_quoting_are_written_to_read_back(tmp_path):
    from tiltcal.formats.points_csv import write_points_csv

    labels = ("#1", "a,b", 'say "x"', "plain")
    p = tmp_path / "p.csv"
    write_points_csv(p, labels, [0, 1, 2, 3, 0], np.arange(15.0).reshape(5, 3), np.ones((5, 2)))
    assert read_points_csv(p).view_ids == labels


def test_a_manifest_listing_a_file_twice_names_both_rows(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("image,view,z_mm\na.png,v0,0\nb.png,v0,0\n\n./a.png,v1,5\n")
    with pytest.raises(InputError, match=r"manifest rows 1 and 3 both list '\./a\.png'$"):
        read_manifest_rows(p, ("image", "view", "z_mm"))


def test_a_manifest_is_bounded_and_a_device_refused(tmp_path):
    p = tmp_path / "m.csv"
    with p.open("w") as fh:
        fh.write("image,view,z_mm\n")
        fh.truncate(17 * 2**20)
    with pytest.raises(InputError, match="larger than 16 MiB, too large for a manifest$"):
        read_manifest_rows(p, ("image", "view", "z_mm"))
    with pytest.raises(InputError, match="^/dev/zero: cannot read: a character device, not a file$"):
        read_manifest_rows("/dev/zero", ("image", "view", "z_mm"))


# --- the fast reader (issue 10): the same PointSets and messages as the row-by-row reader ------


def _result(path):
    """``read_points_csv(path)``, or the message of its InputError."""
    try:
        return read_points_csv(path)
    except InputError as exc:
        return str(exc)


def _fast_and_slow(path):
    """What ``read_points_csv`` gives for ``path`` (parsed at once) and row by row (as a pipe is read)."""
    fast = _result(path)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(tiltcal.formats.points_csv, "_read_fast", lambda p, fh: None)
        return fast, _result(path)


def _identical(a, b):
    """The same PointSet, bit for bit (so -0.0 is not 0.0), dtypes and memory layout included."""
    assert a.view_ids == b.view_ids
    for name in ("view", "points_w", "pixels"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape and x.flags.c_contiguous and y.flags.c_contiguous, name
        assert x.tobytes() == y.tobytes(), name


def _count_fast_chunks(monkeypatch) -> list:
    """A list that gets one item per piece of rows the fast reader parses at once."""
    parsed, fast_chunk = [], tiltcal.formats.points_csv._fast_chunk

    def counted(*args):
        result = fast_chunk(*args)
        if result is not None:
            parsed.append(len(result[0]))
        return result

    monkeypatch.setattr(tiltcal.formats.points_csv, "_fast_chunk", counted)
    return parsed


NUMBER_FORMS = (
    lambda r: f"{r.uniform(-1000, 1000):.6f}",
    lambda r: str(int(r.integers(-(10**6), 10**6))),
    lambda r: f"{r.uniform(-1, 1) * 10.0 ** r.integers(-30, 30):.{r.integers(0, 12)}e}",
    lambda r: f"{r.uniform(-1, 1) * 10.0 ** r.integers(-8, 8):.{r.integers(1, 17)}E}",
    lambda r: repr(float(r.uniform(-1e4, 1e4))),
    lambda r: f"{r.uniform(-1, 1):.20f}",
    lambda r: str(r.choice(["+1", "-0", "-0.0", "0.", ".5", "-.5", "+.5e-3", "5.E2", "00012.50", "1e022", "1e-22"])),
    lambda r: str(r.choice(["9007199254740993", "123456789012345678", "0.30000000000000004", " 7", "8 ", "1e+0005"])),
)
LABELS = ("0", "1", "01", "7", "-1", "1.5", "e5", "a", "view_03", "view_10", "x" * 16, "x" * 17, "left camera #2")


def _random_csv(rng, rows: int, eol: str, extra: int, skipped: bool) -> str:
    """A valid points CSV: labels text and numbers, numbers in many forms, columns in any order."""
    names = ["view", "X", "Y", "Z", "u", "v"] + [f"note{k}" for k in range(extra)]
    header = list(rng.permutation(names)) if rng.random() < 0.5 else names
    lines = [",".join(header)]
    labels = rng.choice(LABELS, size=int(rng.integers(1, len(LABELS))), replace=False)
    for _ in range(rows):
        row = {c: NUMBER_FORMS[int(rng.integers(len(NUMBER_FORMS)))](rng) for c in names[1:6]}
        row["view"] = str(rng.choice(labels))
        row.update({f"note{k}": str(rng.choice(["", "x", "nan", "any text"])) for k in range(extra)})
        lines.append(",".join(row[c] for c in header))
        if skipped and rng.random() < 0.01:
            lines.append(str(rng.choice(["", "# a comment", "   "])))
    return eol.join(lines) + eol


@pytest.mark.parametrize("seed", range(12))
def test_fast_reader_gives_the_row_by_row_point_sets(tmp_path, monkeypatch, seed):
    rng = np.random.default_rng(seed)
    if seed % 3:  # small pieces and batches: labels and rows across them
        monkeypatch.setattr(tiltcal.formats.points_csv, "CHUNK_CHARS", int(rng.integers(50, 5000)))
        monkeypatch.setattr(tiltcal.formats.points_csv, "FAST_BATCH_ROWS", int(rng.integers(1, 50)))
    # comments and blank lines now and then: their pieces are read row by row, the others at once
    eol, extra, skipped = ("\n", "\r\n")[seed % 2], seed % 4 // 2 * (1 + seed % 3), seed % 3 == 1
    text = _random_csv(rng, int(rng.integers(200, 2000)), eol, extra, skipped)
    p = tmp_path / "p.csv"
    p.write_text(text, encoding=("utf-8", "utf-8-sig")[seed % 3 == 0])
    parsed = _count_fast_chunks(monkeypatch)
    fast, slow = _fast_and_slow(p)
    assert parsed, "the fast reader parsed nothing"
    _identical(fast, slow)


# read at once, or by float() (digits over 2**53, over 16 characters, powers of ten over 22)
NUMBERS = "1 -0 +.5e-3 5. 0.1 1e22 1e23 1e-22 9007199254740993 1.7976931348623157e308 4.9e-324 -2.2250738585072014e-308"
NUMBERS += " 0.30000000000000004 123456789.123456789 -1234567890123456 7.0e-0000000000000000001 -12345678.12345678"


@pytest.mark.parametrize("value", NUMBERS.split())
def test_fast_reader_reads_numbers_as_float_does(tmp_path, monkeypatch, value):
    p = tmp_path / "p.csv"
    p.write_text("view,X,Y,Z,u,v\n" + "".join(f"v{i % 3},{value},{i},-{i}.5,{value},{i}e-3\n" for i in range(50)))
    parsed = _count_fast_chunks(monkeypatch)
    pts = read_points_csv(p)
    assert parsed == [50]
    assert pts.points_w[:, 0].tobytes() == pts.pixels[:, 0].tobytes() == np.full(50, float(value)).tobytes()


NOT_NUMBERS = ("x", "1_0", "infinity", "Infinity", "nan", "inf", "-inf", "१२", "0x10", "1e", "--1", "\u20031", "1 2")
REFUSED = [
    *((f"a,1,{v},3,4,5", f"data row 31: {v.strip()!r} is not a number") for v in NOT_NUMBERS + ("", "-", ".", "1.2.3")),
    ("a,1,2,3,4,1e400", "data row 31: NaN or infinite value"),
    (",1,2,3,4,5", "data row 31 has an empty view label"),
    ("  ,1,2,3,4,5", "data row 31 has an empty view label"),
    ("a,1,2,3,4", "data row 31 has 5 fields, expected 6"),
    ("a,1,2,3,4,5,x", "data row 31 has 7 fields, expected 6"),
    ("L" * 300 + ",1,2,3,4,5", "data row 31: the view label has 300 characters, at most 256"),
    ('a,1,2,3,4,"5', "data row 31: a quoted field is not closed on its line"),
    ("a,1,2,3,4," + "5" * 70_000, "line 33 is longer than 65536 characters"),
    ("\xff,1,2,3,4,5", "not a UTF-8 text file"),  # '\xff' is written as the byte 0xFF
]


@pytest.mark.parametrize(("row", "message"), REFUSED)
@pytest.mark.parametrize("small_pieces", [False, True])
def test_fast_reader_refuses_what_the_row_by_row_reader_refuses(tmp_path, monkeypatch, row, message, small_pieces):
    if small_pieces:
        monkeypatch.setattr(tiltcal.formats.points_csv, "CHUNK_CHARS", 300)
        monkeypatch.setattr(tiltcal.formats.points_csv, "FAST_BATCH_ROWS", 7)
    good = [f"v{i % 4},{i},{i * 0.5},-{i}.25,{i}e-3,{i % 7}" for i in range(60)]
    p = tmp_path / "p.csv"
    text = "\n".join(["# points", "view,X,Y,Z,u,v", *good[:30], row, *good[30:]]) + "\n"
    p.write_bytes(text.encode("utf-8").replace("\xff".encode(), b"\xff"))
    assert _fast_and_slow(p) == (f"{p}: {message}", f"{p}: {message}")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty file (expected the header view,X,Y,Z,u,v)"),
        ("# only a comment\n\n", "empty file (expected the header view,X,Y,Z,u,v)"),
        ("view,X,Y,Z,u,v\n", "no data rows after the header"),
        ("view,X,Y,Z,u,v\n" + "a,1,2,3,4,5\n" * 100, "all points are identical"),
        ("view;X;Y;Z;u;v\na;1;2;3;4;5\n", "the header is separated by ';' - tiltcal reads comma-separated files"),
    ],
)
def test_fast_reader_refuses_empty_and_degenerate_files_alike(tmp_path, text, message):
    p = tmp_path / "p.csv"
    p.write_text(text)
    fast, slow = _fast_and_slow(p)
    assert fast == slow and fast.startswith(f"{p}: {message}")


def test_comments_longer_than_a_chunk_before_the_header_are_skipped(tmp_path, monkeypatch):
    # the row-by-row reader once failed with an IndexError after CHUNK_CHARS of comments
    monkeypatch.setattr(tiltcal.formats.points_csv, "CHUNK_CHARS", 100)
    p = tmp_path / "p.csv"
    p.write_text("# a comment line\n" * 20 + "view,X,Y,Z,u,v\na,1,2,3,4,5\nb,2,3,4,5,6\n")
    fast, slow = _fast_and_slow(p)
    _identical(fast, slow)
    assert fast.view_ids == ("a", "b")
