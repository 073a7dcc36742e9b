"""The compiled kernels (``src/tiltcal/solve/_reprojection.c``, ``_schur.c``, ``src/tiltcal/sim/_render.c``);
everything else is in pyproject.toml.

They need only a C99 compiler and CPython's headers, which ``pip install .`` finds on the machine.
"""

from setuptools import Extension, setup

BUFFERS = "src/tiltcal/_buffers.h"  # the kernels' shared buffer checks (in the sdist by MANIFEST.in)

setup(
    ext_modules=[
        Extension(
            f"tiltcal.solve.{name}", [f"src/tiltcal/solve/{name}.c"], depends=[BUFFERS], extra_compile_args=["-O3"]
        )
        for name in ("_reprojection", "_schur")
    ]
    # the renderer's: bit for bit the NumPy path's numbers, so no fused multiply-adds
    + [Extension("tiltcal.sim._render", ["src/tiltcal/sim/_render.c"], depends=[BUFFERS],
                 extra_compile_args=["-O3", "-ffp-contract=off"])]
)
