"""Property-based tests of the CSV reader and the CLI on generated hostile input (hypothesis).

Never a traceback: the reader returns valid arrays or raises InputError; the CLI exits 0 with a
valid JSON file or 2 with one line on stderr and no file.
"""

import json

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tiltcal.cli import main
from tiltcal.io import InputError, read_points_csv
from tiltcal.simulate import paper_dataset

CELL = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**6), 10**6).map(str),
    st.sampled_from(["", " ", "nan", "inf", "-inf", "1e400", "abc", '"', '""', "1,2", "\x00", "é", "1_0", "0x10"]),
    st.text(max_size=6),
)
HEADER = st.one_of(
    st.just("view,X,Y,Z,u,v"),
    st.just("u,v,view,Z,Y,X"),
    st.lists(st.sampled_from(["view", "X", "Y", "Z", "u", "v", "w", ""]), min_size=0, max_size=8).map(",".join),
)
ROW = st.lists(CELL, min_size=0, max_size=8).map(",".join)
TEXT = st.tuples(HEADER, st.lists(st.one_of(ROW, st.just(""), st.just("# c")), max_size=30)).map(
    lambda t: "\n".join([t[0], *t[1]]) + "\n"
)
BYTES = st.one_of(TEXT.map(lambda s: s.encode("utf-8", "surrogatepass")), st.binary(max_size=200))

BASE = paper_dataset(noise_px=0.1, seed=0)


def _valid_rows(n):
    return [f"a,{p[0]},{p[1]},{p[2]},{q[0]},{q[1]}" for p, q in zip(BASE.points_w[:n], BASE.pixels[:n])]


@st.composite
def corrupted_dataset(draw):
    """A real calibration CSV with a few cells, rows or labels broken (or none)."""
    n = draw(st.integers(0, 400))
    rows = _valid_rows(n)
    for _ in range(draw(st.integers(0, 4))):
        if not rows:
            break
        i = draw(st.integers(0, len(rows) - 1))
        cells = rows[i].split(",")
        j = draw(st.integers(0, len(cells) - 1))
        cells[j] = draw(CELL)
        if draw(st.booleans()):
            cells = cells[: draw(st.integers(0, len(cells)))]
        rows[i] = ",".join(cells)
    return "\n".join(["view,X,Y,Z,u,v", *rows]) + "\n"


@settings(max_examples=2000, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(data=BYTES)
def test_reader_returns_valid_arrays_or_input_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("r") / "p.csv"
    path.write_bytes(data)
    try:
        pts = read_points_csv(path)
    except InputError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    n = len(pts.view)
    assert pts.points_w.shape == (n, 3) and pts.pixels.shape == (n, 2) and n > 0
    assert np.all(np.isfinite(pts.points_w)) and np.all(np.isfinite(pts.pixels))
    assert pts.view.min() == 0 and pts.view.max() == len(pts.view_ids) - 1


@settings(
    max_examples=500,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(text=st.one_of(corrupted_dataset(), TEXT))
def test_cli_exits_0_with_a_file_or_2_with_one_line(tmp_path_factory, capsys, text):
    d = tmp_path_factory.mktemp("c")
    path, out = d / "p.csv", d / "out.json"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    capsys.readouterr()
    rc = main(["calibrate", str(path), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480", "-o", str(out)])
    err = capsys.readouterr().err
    if rc == 0:
        doc = json.loads(out.read_text())
        assert np.isfinite(doc["focal_length_mm"]) and doc["rms_px"] >= 0
        assert all(line.startswith("tiltcal: warning: ") for line in err.splitlines())
    else:
        assert rc == 2, err
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("tiltcal: error: "), err
        assert not out.exists()
    assert sorted(p.name for p in d.iterdir()) in (["p.csv"], ["out.json", "p.csv"])
