"""The detection sidecar ``POINTS.csv.detect.json``: its path, the digest binding it to its CSV, and the
image size it records."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from pathlib import Path

from tiltcal.base.errors import InputError, shorten
from tiltcal.base.files import read_input_bytes

__all__ = ["MAX_SIDECAR_BYTES", "sidecar_path", "points_digest", "sidecar_image_size"]


MAX_SIDECAR_BYTES = 64 << 20


def sidecar_path(points: str | os.PathLike) -> Path:
    """``POINTS.detect.json``: the sidecar ``tiltcal detect`` writes beside the points CSV ``POINTS``."""
    p = Path(points)
    return p.with_name(p.name + ".detect.json")


def points_digest(path: str | os.PathLike) -> str:
    """The SHA-256 (hex) of a file: what binds a sidecar to the points CSV it was written with."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _sidecar_size(side: Path, points: Path, view_ids: Sequence[str]) -> tuple[int, int] | None | str:
    """The ``image_size`` of the sidecar ``side`` of the CSV ``points`` of ``view_ids``; None without one; or why
    it is unusable (not written with this very CSV, or sizes that disagree)."""
    try:
        data = read_input_bytes(side, MAX_SIDECAR_BYTES, "a detect sidecar")
    except InputError as exc:
        return str(exc).removeprefix(f"{side}: ")
    try:
        doc = json.loads(data.decode("utf-8"))
        found = [im["view"] for im in doc["images"] if im["status"] == "found"]
    except (ValueError, RecursionError, KeyError, TypeError) as exc:
        return f"not the sidecar of tiltcal detect: {shorten(exc, 80)}"
    if list(dict.fromkeys(found)) != list(view_ids):
        return "its images are not the views of the points CSV: the sidecar of another detection"
    size = doc.get("image_size")
    if size is None:
        return None
    if not (isinstance(size, list) and len(size) == 2 and all(type(s) is int and 0 < s < 2**31 for s in size)):
        return f"image_size {shorten(size, 40)} is not two positive whole numbers"
    if doc.get("points_sha256") != points_digest(points):
        return f"not written with this {points.name} (points_sha256 differs: another detection, or an edited CSV)"
    if any(im.get("image_size") != size for im in doc["images"] if im["status"] == "found"):
        return f"its images' image_size disagree with its image_size {size[0]} x {size[1]}"
    return size[0], size[1]


def sidecar_image_size(
    points: str | os.PathLike, view_ids: Sequence[str], given: Sequence[int] | None = None
) -> tuple[int, int]:
    """The image size of a points CSV: ``given`` (``--image-size``) checked against the sidecar, else the sidecar's.

    The sidecar (:func:`sidecar_path`) is used when it exists, is the one ``tiltcal detect`` wrote
    with this CSV (the views of its found images are the CSV's ``view_ids``, in order) and records
    ``image_size``. With ``given`` a sidecar that is not usable (older, of another detection, not
    one of detect's) is ignored, as before sidecars had the size.

    Raises
    ------
    InputError
        ``given`` disagrees with the sidecar's size; nothing given and no usable sidecar
        ("give --image-size W H", with the reason).
    """
    side = sidecar_path(points)
    size = _sidecar_size(side, Path(points), view_ids) if os.path.lexists(side) else None
    if given is not None:
        given = (int(given[0]), int(given[1]))
        if isinstance(size, tuple) and size != given:
            raise InputError(
                f"{points}: --image-size {given[0]} {given[1]} disagrees with the images it was detected in "
                f"({side.name}: image_size {size[0]} {size[1]})"
            )
        return given
    if isinstance(size, tuple):
        return size
    if not os.path.lexists(side):
        why = f"no {side.name} beside it"
    else:
        why = f"{side}: {size or 'no image_size, as an older tiltcal detect wrote it'}"
    raise InputError(f"{points}: no image size: give --image-size W H ({why})")

