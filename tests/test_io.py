"""The points CSV reader and the atomic writer."""

import numpy as np
import pytest

from tiltcal.io import InputError, read_points_csv, write_atomic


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
        ("view,X,Y,Z,u,v,w\na,1,2,3,4,5,6\n", "header must name"),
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
