"""The compiled reprojection kernel (``src/tiltcal/solve/_reprojection.c``); everything else is in pyproject.toml.

It needs only a C99 compiler and CPython's headers, which ``pip install .`` finds on the machine.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension("tiltcal.solve._reprojection", ["src/tiltcal/solve/_reprojection.c"], extra_compile_args=["-O3"])
    ]
)
