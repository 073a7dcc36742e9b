"""OpenCV calibration files: the one module that reads them (:mod:`tiltcal.formats.export` writes them).

:class:`OpenCVCalibration` holds what such a file holds; :meth:`OpenCVCalibration.read` reads any YAML,
XML or JSON file ``cv2.FileStorage`` reads, with the keys of OpenCV's camera-calibration tutorial
(``tiltcal export --format opencv-yaml`` writes them too) or their common alternatives:

=====================  ==========================================  ====================================
what                   keys (the first is the tutorial's)           value
=====================  ==========================================  ====================================
camera matrix          ``camera_matrix``, ``K``, ``cameraMatrix``    3 x 3 (or 9 values), no skew
distortion             ``distortion_coefficients``, ``D``,           4, 5, 8, 12 or 14 values, OpenCV's
                       ``dist_coeffs``, ``distCoeffs``               order ``k1 k2 p1 p2 k3 k4 k5 k6 s1
                                                                     s2 s3 s4 tauX tauY``
image size (optional)  ``image_width`` and ``image_height``, or      px
                       ``image_size``, ``imageSize`` ``[W, H]``
poses (optional)       ``extrinsic_parameters``                      V x 6: ``rvec`` (rad), ``tvec``
view RMS (optional)    ``per_view_reprojection_errors``             V values, px
RMS (optional)         ``avg_reprojection_error``, ``rms_px``,       px
                       ``rms``
pixel pitch (opt.)     ``pixel_size_mm``                             ``[sx, sy]`` mm (tiltcal's export)
lens model (optional)  ``lens_model``                                tiltcal's model name (its export);
                                                                     it must hold every non-zero
                                                                     coefficient
=====================  ==========================================  ====================================

A matrix may be OpenCV's ``!!opencv-matrix`` (``rows``, ``cols``, ``dt``, ``data``), a map of ``rows``,
``cols`` and ``data`` (ROS's ``camera_info`` YAML), a list of numbers or a list of rows. Two keys of one
row (``camera_matrix`` and ``K``) in one file are refused: which one is meant is not known.

The file is read by tiltcal (:func:`tiltcal.base.files.read_input_bytes`: a regular file of at most
``MAX_FILE_BYTES``) and parsed by OpenCV from memory, so OpenCV never opens a path (none can crash it or
make it log to stderr); every problem is one :class:`~tiltcal.base.errors.InputError` line naming the file and
the key. :func:`read_opencv` is the whole way from a file to a
:class:`~tiltcal.formats.calibration_file.CalibrationFile`.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tiltcal.base.errors import InputError, shorten
from tiltcal.base.files import read_input_bytes
from tiltcal.formats.calibration_file import MAX_COORDINATE, MAX_ROTATION_RAD, CalibrationFile, ViewRecord
from tiltcal.formats.calibration_file import MAX_FILE_BYTES as JSON_BYTES
from tiltcal.model.camera import Intrinsics, Pose, from_opencv
from tiltcal.model.parameters import LENS_PARAMETER_NAMES, PARAMETER_GROUPS, lens_model

__all__ = ["MAX_FILE_BYTES", "OPENCV_KEYS", "OpenCVCalibration", "read_opencv", "read_camera_file", "implied_model"]

MAX_FILE_BYTES = 64 << 20
OPENCV_COEFFICIENT_COUNTS = (4, 5, 8, 12, 14)
OPENCV_KEYS = {
    "camera_matrix": ("camera_matrix", "K", "cameraMatrix"),
    "dist_coeffs": ("distortion_coefficients", "D", "dist_coeffs", "distCoeffs"),
    "image_size": ("image_size", "imageSize"),
    "extrinsics": ("extrinsic_parameters",),
    "view_rms": ("per_view_reprojection_errors",),
    "rms": ("avg_reprojection_error", "rms_px", "rms"),
    "pixel_size": ("pixel_size_mm",),
    "lens_model": ("lens_model",),
}


class _BadValue(ValueError):
    """A value that is not what its key needs; the message is the reason, the caller adds file and key."""


@dataclass(frozen=True, eq=False)
class OpenCVCalibration:
    """What an OpenCV calibration file holds (the module docstring lists the keys).

    Attributes
    ----------
    camera_matrix : (3, 3) array
        ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``, px.
    dist_coeffs : (k,) array
        OpenCV's distortion coefficients, ``k`` in 0, 4, 5, 8, 12, 14 (dimensionless; ``tauX, tauY`` rad).
    image_size : (W, H) or None
        px, when the file gives it.
    extrinsics : (V, 6) array or None
        Each view's ``rvec`` (rad) and ``tvec`` (the file's length unit), when the file gives them.
    rms_px : float or None
        The RMS reprojection error the file reports, px.
    view_rms_px : (V,) array or None
        Each view's RMS, px (``per_view_reprojection_errors``).
    pixel_size_mm : (sx, sy) or None
        The pixel pitch, when the file records it (tiltcal's export does).
    lens_model : str or None
        The lens model's name, when the file records it (tiltcal's export does); else
        :func:`implied_model` of the coefficients is the model.
    source : str
        The file it was read from, for messages.
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    image_size: tuple[int, int] | None = None
    extrinsics: np.ndarray | None = None
    rms_px: float | None = None
    view_rms_px: np.ndarray | None = None
    pixel_size_mm: tuple[float, float] | None = None
    lens_model: str | None = None
    source: str = field(default="", compare=False)

    # --- reading ------------------------------------------------------------------------------

    @classmethod
    def read(cls, path: str | os.PathLike) -> OpenCVCalibration:
        """Read an OpenCV calibration file (YAML, XML or JSON).

        Raises
        ------
        InputError
            One line naming the file and, for a bad or missing value, its key: not a regular file, too
            large, not UTF-8 text, not a file OpenCV parses, no camera matrix, a wrong shape, skew...
        """
        p = Path(path)
        data = read_input_bytes(p, MAX_FILE_BYTES, "an OpenCV calibration file")
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            raise InputError(f"{p}: not an OpenCV calibration file (not UTF-8 text)") from None
        return cls.parse(text, str(p))

    @classmethod
    def parse(cls, text: str, source: str = "<text>") -> OpenCVCalibration:
        """:meth:`read` of a file's text; ``source`` names it in messages."""
        import cv2  # deferred: start-up time

        if "\x00" in text or not text.strip():
            raise InputError(f"{source}: not an OpenCV calibration file ({'empty' if not text.strip() else 'binary'})")
        try:
            fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
            opened = fs.isOpened()
        except Exception as exc:  # cv2.error, or the SystemError its binding raises with it
            raise InputError(f"{source}: not a YAML, XML or JSON file OpenCV reads ({_parse_error(exc)})") from None
        if not opened:
            raise InputError(f"{source}: not a YAML, XML or JSON file OpenCV reads")
        try:
            root = fs.root()
            if not root.isMap():
                raise InputError(f"{source}: not an OpenCV calibration file (its top level is not a map of keys)")
            return cls._from_root(root, source)
        finally:
            fs.release()

    @classmethod
    def _from_root(cls, root, source: str) -> OpenCVCalibration:
        keys = set(root.keys())

        def get(what: str, check, required: bool = False):
            """``(key, value)`` of the first of ``what``'s keys present; ``(None, None)`` if none is."""
            names = [k for k in OPENCV_KEYS[what] if k in keys]
            if not names:
                if required:
                    alt = OPENCV_KEYS[what]
                    also = f" (nor {', '.join(alt[1:])})" if len(alt) > 1 else ""
                    raise InputError(f"{source}: no {alt[0]}{also}")
                return None, None
            values = [_value(source, k, root.getNode(k), check) for k in names]
            for k, v in zip(names[1:], values[1:]):  # the same value twice (tiltcal's rms_px) is no question
                if not np.array_equal(np.asarray(v), np.asarray(values[0])):
                    raise InputError(f"{source}: {names[0]} and {k} differ: which is the {what.replace('_', ' ')}?")
            return names[0], values[0]

        k_key, k = get("camera_matrix", _camera_matrix, required=True)
        _, d = get("dist_coeffs", _dist_coeffs, required=True)
        try:
            from_opencv(k, d, (1.0, 1.0))  # what the model cannot be (skew...): checked once, for every use
        except ValueError as exc:
            raise InputError(f"{source}: {k_key}: {exc}") from None
        size = _image_size(root, keys, source, get)
        _, ext = get("extrinsics", _extrinsics)
        key, view_rms = get("view_rms", _nonnegative_vector)
        if view_rms is not None and (ext is None or len(view_rms) != len(ext)):
            views = "no extrinsic_parameters" if ext is None else f"{len(ext)} views in extrinsic_parameters"
            raise InputError(f"{source}: {key}: {len(view_rms)} values for {views}")
        _, rms = get("rms", _rms)
        _, pitch = get("pixel_size", _pixel_size)
        key, model = get("lens_model", _model_name)
        if model is not None:
            held = set(lens_model(model).parameter_names)
            outside = [n for n in implied_model(from_opencv(k, d, (1.0, 1.0)))[1] if n not in held]
            if outside:
                raise InputError(f"{source}: {key}: model {model} has no {outside[0]}, which is not 0 in the file")
        return cls(k, d, size, ext, rms, view_rms, pitch, model, source)

    # --- conversions --------------------------------------------------------------------------

    def to_intrinsics(self, pixel_size_mm) -> Intrinsics:
        """The camera as :class:`~tiltcal.model.camera.Intrinsics` (:func:`tiltcal.model.camera.from_opencv`).

        ``pixel_size_mm`` ``(sx, sy)`` gives ``lambda = fy sy``; with ``fx != fy`` the returned pitch is
        ``(lambda / fx, sy)``, the ratio the calibration implies (``sx`` is not used).
        """
        return from_opencv(self.camera_matrix, self.dist_coeffs, pixel_size_mm)

    def aspect_note(self, pixel_size_mm) -> str | None:
        """Why :meth:`to_intrinsics` does not keep ``sx`` of ``pixel_size_mm``, or None when it does.

        ``fx != fy`` (a calibration that did not fix the aspect ratio) makes the pitch ``(lambda / fx,
        sy)``; a message when that differs from the ``sx`` given by more than 1e-9 of it.
        """
        sx = self.to_intrinsics(pixel_size_mm).pixel_size_mm[0]
        if abs(sx - pixel_size_mm[0]) <= 1e-9 * pixel_size_mm[0]:
            return None
        fx, fy = self.camera_matrix[0, 0], self.camera_matrix[1, 1]
        return (
            f"fx = {fx:.8g} px and fy = {fy:.8g} px imply sx = {sx:.8g} mm for sy = {pixel_size_mm[1]:.8g} mm, "
            f"not {pixel_size_mm[0]:.8g}: the camera keeps the aspect ratio it was calibrated with"
        )

    def poses(self) -> tuple[Pose, ...]:
        """The views' poses from ``extrinsics`` (none without them)."""
        if self.extrinsics is None:
            return ()
        return tuple(Pose.from_arrays(e[:3], e[3:]) for e in self.extrinsics)

    def to_calibration_file(self, pixel_size_mm, image_size=None):
        """The :class:`~tiltcal.formats.calibration_file.CalibrationFile` of this camera.

        Parameters
        ----------
        pixel_size_mm : (sx, sy)
            mm per pixel (see :meth:`to_intrinsics`).
        image_size : (W, H) or None
            px; None takes the file's. A size given that differs from the file's is refused.

        Returns
        -------
        CalibrationFile
            ``method = "opencv"``, ``model`` the file's or the one the non-zero coefficients imply
            (:func:`implied_model`),
            every sigma NaN (unknown), the views from ``extrinsics``
            (``init = "opencv"``, their point counts 0: the file does not say), the file's RMS (NaN if none).

        Raises
        ------
        InputError
            No image size anywhere, or one that disagrees with the file's; or a coefficient the
            calibration JSON of this version cannot hold (it would be lost).
        """
        size = self._image_size(image_size)
        intr = self.to_intrinsics(pixel_size_mm)
        rms_views = self.view_rms_px if self.view_rms_px is not None else np.full(len(self.poses()), np.nan)
        views = tuple(
            ViewRecord(str(i), 0, pose, float(r), "opencv") for i, (pose, r) in enumerate(zip(self.poses(), rms_views))
        )
        cf = CalibrationFile(
            method="opencv",
            image_size=size,
            intrinsics=intr,
            intrinsic_sigma=np.full(len(LENS_PARAMETER_NAMES), np.nan),
            rms_px=math.nan if self.rms_px is None else float(self.rms_px),
            n_points=0,
            views=views,
            init="opencv",
            model=self.lens_model or implied_model(intr)[0],
        )
        try:  # what the JSON keeps (the tilt in degrees: not to the bit), and its checks (a focal length < 1e6 mm)
            kept = CalibrationFile.from_dict(cf.to_dict()).intrinsics
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{self.source}: not a camera a calibration file can hold ({exc})") from None
        same = np.isclose(kept.vector(LENS_PARAMETER_NAMES), intr.vector(LENS_PARAMETER_NAMES), rtol=1e-12, atol=0)
        lost = [n for n, ok in zip(LENS_PARAMETER_NAMES, same) if not ok]
        if lost:
            n = lost[0]
            raise InputError(
                f"{self.source}: {n} = {intr.value(n):.6g}: the calibration JSON of this tiltcal version would "
                f"hold {kept.value(n):.6g} (every coefficient it cannot hold: {', '.join(lost)})"
            )
        return cf

    def _image_size(self, image_size) -> tuple[int, int]:
        if image_size is None:
            if self.image_size is None:
                raise InputError(f"{self.source}: no image size in the file (image_width and image_height); give one")
            return self.image_size
        size = (int(image_size[0]), int(image_size[1]))
        if self.image_size is not None and size != self.image_size:
            have = f"{self.image_size[0]} x {self.image_size[1]}"
            raise InputError(f"{self.source}: the image size {size[0]} x {size[1]} given, the file says {have}")
        return size


def read_opencv(path: str | os.PathLike, pixel_size_mm, image_size=None):
    """Read an OpenCV calibration file as a :class:`~tiltcal.formats.calibration_file.CalibrationFile`.

    Parameters
    ----------
    path : str or os.PathLike
        A YAML, XML or JSON file (the keys: :mod:`tiltcal.formats.opencv_file`).
    pixel_size_mm : (sx, sy)
        mm per pixel: ``lambda = fy sy``; with ``fx != fy`` the pitch becomes ``(lambda / fx, sy)``.
    image_size : (W, H) or None
        px, when the file does not give it (given and different from the file's: refused).

    Raises
    ------
    InputError
        One line naming the file and the key (:meth:`OpenCVCalibration.read`,
        :meth:`OpenCVCalibration.to_calibration_file`).
    """
    return OpenCVCalibration.read(path).to_calibration_file(pixel_size_mm, image_size)


def implied_model(intr: Intrinsics) -> tuple[str, tuple[str, ...]]:
    """The smallest lens model (:func:`tiltcal.model.parameters.lens_model` name) holding ``intr``'s non-zero
    coefficients, and those coefficients (canonical order).

    The radial part is ``rational`` if any of ``k4..k6`` is non-zero, else the highest non-zero of
    ``k3, k2, k1`` (``k1`` when none is); then ``+tangential``, ``+prism``, ``+tilt`` for each part with
    a non-zero coefficient.
    """
    nonzero = tuple(n for n in LENS_PARAMETER_NAMES[3:] if intr.value(n) != 0)
    if set(nonzero) & {"k4", "k5", "k6"}:
        radial = "rational"
    else:
        radial = next((k for k in ("k3", "k2", "k1") if k in nonzero), "k1")
    parts = [p for p in ("tangential", "prism", "tilt") if set(nonzero) & set(PARAMETER_GROUPS[p])]
    return lens_model("+".join([radial, *parts])).name, nonzero


def _parse_error(exc: BaseException) -> str:
    """OpenCV's reason, ``line N: ...``, from its message (which quotes the whole text as the file name)."""
    text = str(exc.__cause__ or exc).strip()
    m = re.search(r"\((\d+)\): ([^\n]*?)'?$", text)
    return f"line {m.group(1)}: {shorten(m.group(2), 80)}" if m else "a parsing error"


# --- values of nodes: each check takes the node's array and returns the value or raises _BadValue ----


def _node_array(n) -> np.ndarray:
    """A node's numbers as an array: a matrix (2-D), a list (1-D), a list of rows (2-D) or a number (0-D)."""
    if n.isMap():
        names = set(n.keys())
        if "dt" in names:
            try:
                m = n.mat()
            except Exception:  # cv2.error
                raise _BadValue("not a readable opencv-matrix") from None
            if m is None:
                raise _BadValue("an empty matrix")
            return np.asarray(m, float).reshape(m.shape[0], -1) if m.ndim >= 2 else np.asarray(m, float)
        if "data" in names:  # ROS camera_info: rows, cols, data
            data = _node_array(n.getNode("data"))
            if data.ndim != 1:
                raise _BadValue("data is not a list of numbers")
            if "rows" in names and "cols" in names:
                rows, cols = (_whole(n.getNode(k).real()) for k in ("rows", "cols"))
                if rows * cols != data.size:
                    raise _BadValue(f"{data.size} values in data for {rows} x {cols}")
                return data.reshape(rows, cols)
            return data
        raise _BadValue("a map without data")
    if n.isSeq():
        items = [n.at(i) for i in range(n.size())]
        if all(it.isReal() or it.isInt() for it in items):
            return np.array([it.real() for it in items], float)
        if items and all(it.isSeq() for it in items):
            rows = [_node_array(it) for it in items]
            if any(r.ndim != 1 or r.size != rows[0].size for r in rows):
                raise _BadValue("rows of different lengths")
            return np.array(rows, float)
        raise _BadValue("not a list of numbers")
    if n.isReal() or n.isInt():
        return np.array(n.real(), float)
    if n.isString():
        raise _BadValue(f"{shorten(n.string(), 30)!r} is not a number")
    raise _BadValue("no value")


def _model_name(n) -> str:
    """A node holding a lens model's name (the node itself: the one text value)."""
    if not n.isString():
        raise _BadValue("expected a lens model's name, e.g. k2+tilt")
    try:
        return lens_model(n.string()).name
    except ValueError as exc:
        raise _BadValue(str(exc)) from None


def _whole(x: float) -> int:
    if not (math.isfinite(x) and x == int(x) and 0 <= x < 2**31):
        raise _BadValue(f"{x!r} is not a count")
    return int(x)


def _finite(a: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(a)):
        raise _BadValue("a NaN or infinite value")
    return a


def _shape(a: np.ndarray) -> str:
    return " x ".join(str(s) for s in a.shape) if a.ndim else "a number"


def _camera_matrix(a: np.ndarray) -> np.ndarray:
    if a.size == 9 and a.ndim <= 2:
        a = a.reshape(3, 3)
    if a.shape != (3, 3):
        raise _BadValue(f"expected 3 x 3, got {_shape(a)}")
    return _finite(a)


def _dist_coeffs(a: np.ndarray) -> np.ndarray:
    if a.ndim > 2 or (a.ndim == 2 and min(a.shape) > 1):
        raise _BadValue(f"expected a row or a column of coefficients, got {_shape(a)}")
    a = a.reshape(-1)
    if a.size not in (0, *OPENCV_COEFFICIENT_COUNTS):
        raise _BadValue(f"{a.size} coefficients; OpenCV has 4, 5, 8, 12 or 14")
    return _finite(a)


def _extrinsics(a: np.ndarray) -> np.ndarray:
    if a.ndim == 1 and a.size == 6:
        a = a.reshape(1, 6)
    if a.ndim != 2 or a.shape[1] != 6:
        raise _BadValue(f"expected V x 6 (rvec, tvec of each view), got {_shape(a)}")
    _finite(a)
    if np.any(np.linalg.norm(a[:, :3], axis=1) > MAX_ROTATION_RAD):
        raise _BadValue(f"view {int(np.argmax(np.linalg.norm(a[:, :3], axis=1)))}: a rotation beyond 4 pi rad")
    if np.any(np.abs(a[:, 3:]) >= MAX_COORDINATE):
        raise _BadValue(f"view {int(np.argmax(np.abs(a[:, 3:]).max(axis=1)))}: a translation beyond {MAX_COORDINATE:g}")
    return a


def _nonnegative_vector(a: np.ndarray) -> np.ndarray:
    a = _finite(a.reshape(-1))
    if np.any(a < 0):
        raise _BadValue("a negative value")
    return a


def _rms(a: np.ndarray) -> float:
    if a.size != 1:
        raise _BadValue(f"expected a number, got {_shape(a)}")
    return float(_nonnegative_vector(a)[0])


def _pixel_size(a: np.ndarray) -> tuple[float, float]:
    a = _finite(a.reshape(-1))
    if a.size != 2 or not np.all((a > 0) & (a < 1e6)):
        raise _BadValue("expected two pitches, mm, positive and below 1e6")
    return float(a[0]), float(a[1])


def _size_pair(a: np.ndarray) -> tuple[int, int]:
    a = a.reshape(-1)
    if a.size != 2:
        raise _BadValue(f"expected [width, height], got {a.size} values")
    try:
        w, h = _whole(float(a[0])), _whole(float(a[1]))
    except _BadValue:
        raise _BadValue("expected two whole numbers of pixels") from None
    if not (w >= 1 and h >= 1):
        raise _BadValue("expected a width and a height of at least 1 px")
    return w, h


def _value(source: str, key: str, n, check):
    """``check`` of the array of the node ``n`` (of the node, for a text value: :func:`_model_name`), the
    file's key ``key``; a bad value names the file and the key."""
    try:
        return check(n) if check is _model_name else check(_node_array(n))
    except _BadValue as exc:
        raise InputError(f"{source}: {key}: {exc}") from None


def _number(a: np.ndarray) -> float:
    if a.size != 1:
        raise _BadValue(f"expected a number, got {_shape(a)}")
    return float(a.ravel()[0])


def _image_size(root, keys: set, source: str, get) -> tuple[int, int] | None:
    """``image_width`` and ``image_height``, or ``image_size`` / ``imageSize``; None when absent."""
    pair = [k for k in ("image_width", "image_height") if k in keys]
    key, size = get("image_size", _size_pair)
    if len(pair) == 1:
        other = "image_height" if pair[0] == "image_width" else "image_width"
        raise InputError(f"{source}: {pair[0]} without {other}")
    if not pair:
        return size
    w, h = (_value(source, k, root.getNode(k), _number) for k in pair)
    try:
        wh = _size_pair(np.array([w, h]))
    except _BadValue as exc:
        raise InputError(f"{source}: image_width, image_height: {exc}") from None
    if size is not None and size != wh:
        raise InputError(f"{source}: image_width, image_height and {key} differ: which is the image size?")
    return wh


def read_camera_file(path: str | os.PathLike):
    """A tiltcal calibration JSON or an OpenCV calibration file, told apart by content.

    A JSON object with a ``schema`` or ``focal_length_mm`` key is tiltcal's
    (:meth:`~tiltcal.formats.calibration_file.CalibrationFile.load`); anything else is read as an OpenCV file
    (:meth:`OpenCVCalibration.parse`: YAML, XML, or OpenCV's JSON).

    Returns
    -------
    CalibrationFile or OpenCVCalibration

    Raises
    ------
    InputError
        One line naming the file (and the key) of either reader.
    """
    p = Path(path)
    data = read_input_bytes(p, max(MAX_FILE_BYTES, JSON_BYTES), "a calibration file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a calibration file (not UTF-8 text)") from None
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError):
        doc = None
    if isinstance(doc, dict) and ("schema" in doc or "focal_length_mm" in doc):
        return CalibrationFile.load(p)
    return OpenCVCalibration.parse(text, str(p))
