"""Property-based tests of the CSV reader, the calibration-file reader and the CLI on generated
hostile input (hypothesis).

Never a traceback: the readers return valid arrays (a checked document) or raise InputError; the
CLI exits 0 with a valid JSON file, which tiltcal reads back, or 2 with one line on stderr and no file.
"""

import functools
import json
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tiltcal.base.errors import InputError
from tiltcal.cli.main import main
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.formats.export import opencv_yaml
from tiltcal.formats.points_csv import read_points_csv
from tiltcal.sim.simulate import paper_dataset

CELL = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**6), 10**6).map(str),
    st.sampled_from(["", " ", "nan", "inf", "-inf", "1e400", "abc", '"', '""', "1,2", "\x00", "é", "1_0", "0x10"]),
    st.sampled_from(["१२", " 1 ", "infinity", "+.5e3", '"a\nb"', '"1', "\u2003" + "1", "L" * 300]),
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


@settings(max_examples=600, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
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
    max_examples=150,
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
    # the paper's model and no evidence: the input handling is what is tested here (fast)
    args = ["--pixel-size", "0.01", "0.01", "--image-size", "640", "480", "--model", "k2+tilt", "--no-tilt-evidence"]
    rc = main(["calibrate", str(path), *args, "-o", str(out)])
    err = capsys.readouterr().err
    if rc == 0:
        doc = json.loads(out.read_text())
        assert np.isfinite(doc["focal_length_mm"]) and doc["rms_px"] >= 0
        cf = CalibrationFile.load(out)  # what tiltcal writes, it reads
        assert cf.n_points == doc["n_points"] and list(cf.view_ids) == [v["id"] for v in doc["views"]]
        verdict = ("tiltcal: the data show", "tiltcal: tilt and decentering")  # the tilt evidence, one line
        assert all(line.startswith(("tiltcal: warning: ", *verdict)) for line in err.splitlines())
    else:
        assert rc == 2, err
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("tiltcal: error: "), err
        assert not out.exists()
    assert sorted(p.name for p in d.iterdir()) in (["p.csv"], ["out.json", "p.csv"])


@functools.cache
def _document() -> dict:
    """A real calibration's document (JSON types), to be broken."""
    from tiltcal import calibrate

    cal = calibrate(BASE.points_w, BASE.pixels, BASE.view, (0.01, 0.01), BASE.image_size)
    return json.loads(json.dumps(CalibrationFile.from_calibration(cal).to_dict()))


def _paths(node, at=()):
    """The key paths of a JSON document, containers and leaves (of a list, its first two items only)."""
    yield at
    items = node.items() if isinstance(node, dict) else enumerate(node[:2]) if isinstance(node, list) else ()
    for k, v in items:
        yield from _paths(v, (*at, k))


HOSTILE = st.one_of(
    st.sampled_from([None, True, 0, -1, 2**31, 10**400, 1e308, -1e308, math.inf, math.nan, "", "x" * 300, [], {}]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(),
    st.text(max_size=5),
    st.lists(st.floats(-10, 10), max_size=4),
    st.recursive(
        st.none() | st.integers(-3, 3), lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=3), c)
    ),
)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(data=st.data())
def test_calibration_reader_returns_a_checked_document_or_input_error(tmp_path_factory, data):
    doc = json.loads(json.dumps(_document()))
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(list(_paths(doc))[1:]))
        parent = functools.reduce(lambda node, k: node[k], path[:-1], doc)
        if data.draw(st.booleans()) or not isinstance(parent, dict):
            parent[path[-1]] = data.draw(HOSTILE)
        else:
            del parent[path[-1]]
    file = tmp_path_factory.mktemp("j") / "c.json"
    file.write_text(json.dumps(doc))
    try:
        cf = CalibrationFile.load(file)
    except InputError as exc:
        assert str(exc).startswith(f"{file}: ") and "\n" not in str(exc) and len(str(exc)) < len(str(file)) + 400
        return
    assert np.isfinite(cf.intrinsics.vector()).all() and all(np.isfinite(v.pose.vector()).all() for v in cf.views)
    json.dumps(cf.to_dict())  # the document it would write again
    assert opencv_yaml(cf).startswith("%YAML")
