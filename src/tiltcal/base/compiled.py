"""The compiled kernels (``src/tiltcal/**/_*.c``, built by ``pip install .``), loaded with a message that says how
to build them when they are missing (a source tree used without an install, or an install that failed)."""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["kernel"]


def kernel(name: str) -> ModuleType:
    """The extension module ``name`` (e.g. ``"tiltcal.solve._reprojection"``).

    Raises
    ------
    ImportError
        One line: which kernel, and the commands that build it (after a change to a ``.c`` file, an editable
        install needs ``pip install -e .`` again).
    """
    try:
        return importlib.import_module(name)
    except ImportError as e:
        raise ImportError(
            f"{name} is not built: tiltcal's C kernels are compiled when it is installed (`pip install .`; in a source "
            "tree `pip install -e .` or `python setup.py build_ext --inplace`, again after a .c file changes)"
        ) from e
