"""The compiled kernels (``src/tiltcal/solve/_reprojection.c``, ``_schur.c``); everything else is in pyproject.toml.

They need only a C99 compiler and CPython's headers, which ``pip install .`` finds on the machine.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(f"tiltcal.solve.{name}", [f"src/tiltcal/solve/{name}.c"], extra_compile_args=["-O3"])
        for name in ("_reprojection", "_schur")
    ]
)
