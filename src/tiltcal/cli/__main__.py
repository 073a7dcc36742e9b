"""``python -m tiltcal.cli``."""

from tiltcal.cli.main import entry

entry()
