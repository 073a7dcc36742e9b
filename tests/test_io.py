"""The points CSV reader and the atomic writer."""

import numpy as np
import pytest

from tiltcal.atomic import write_text as write_atomic
from tiltcal.io import InputError, read_manifest_rows, read_points_csv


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
    import tiltcal.io

    monkeypatch.setattr(tiltcal.io, "CHUNK_ROWS", 2)
    p = tmp_path / "p.csv"
    p.write_text("extra,view,X,Y,Z,u,v\n" + "".join(f"e,a,{i},0,0,1,2\n" for i in range(4)) + "e,a,1,2\n")
    with pytest.raises(InputError, match="data row 5 has 4 fields, expected 7"):
        read_points_csv(p)


def test_manifest_accepts_a_byte_order_mark(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("image,view,z_mm\na.png, v0 ,0\n", encoding="utf-8-sig")
    assert read_manifest_rows(p, ("image", "view", "z_mm")) == [{"image": "a.png", "view": "v0", "z_mm": "0"}]
