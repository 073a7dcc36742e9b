"""The import layers (docs/architecture.md) hold, and an import that points back up breaks them."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LINT = Path(sys.executable).with_name("lint-imports")


def _lint(src: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(src)}  # this tree's tiltcal, before the installed one
    config = str(ROOT / "pyproject.toml")
    return subprocess.run(
        [str(LINT), "--config", config, "--no-cache"], capture_output=True, text=True, env=env, timeout=120
    )


def test_the_layers_are_kept():
    proc = _lint(ROOT / "src")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_an_arrow_back_up_fails_the_contract(tmp_path):
    shutil.copytree(ROOT / "src" / "tiltcal", tmp_path / "tiltcal", ignore=shutil.ignore_patterns("data"))
    camera = tmp_path / "tiltcal" / "model" / "camera.py"
    camera.write_text(camera.read_text(encoding="utf-8") + "\nfrom tiltcal.cli import parser  # noqa\n")
    proc = _lint(tmp_path)
    assert proc.returncode != 0 and "tiltcal.model.camera -> tiltcal.cli.parser" in proc.stdout, proc.stdout
