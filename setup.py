"""The compiled kernels (``src/tiltcal/solve/_reprojection.c``, ``_schur.c``, ``src/tiltcal/sim/_render.c``,
``src/tiltcal/images/_saddle.c``);
everything else is in pyproject.toml.

They need only a C99 compiler and CPython's headers, which ``pip install .`` finds on the machine. Built without
fused multiply-adds (``-ffp-contract=off``): the same numbers from the AVX2 and the baseline builds of a loop (GCC's
``target_clones``), so neither a calibration nor a rendered image depends on the machine's instruction set (they
cost 5-10 %).
"""

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

BUFFERS = "src/tiltcal/_buffers.h"  # the kernels' shared buffer checks (in the sdist by MANIFEST.in)
FLAGS = ["-O3", "-ffp-contract=off"]


class BuildKernels(build_ext):
    """``build_ext`` whose failure says what the kernels need."""

    def build_extension(self, ext):
        try:
            super().build_extension(ext)
        except Exception as e:
            raise SystemExit(
                f"tiltcal: building its C kernel {ext.name} failed ({e}); it needs a C compiler (gcc or clang) and "
                "Python's headers (Debian and Ubuntu: the python3-dev package)"
            ) from e


setup(
    cmdclass={"build_ext": BuildKernels},
    ext_modules=[
        Extension(f"tiltcal.{package}.{name}", [f"src/tiltcal/{package}/{name}.c"], depends=[BUFFERS],
                  extra_compile_args=FLAGS)
        for package, name in (("solve", "_reprojection"), ("solve", "_schur"), ("sim", "_render"), ("images", "_saddle"))
    ],
)
