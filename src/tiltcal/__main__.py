"""``python -m tiltcal``: the command line (as ``tiltcal``)."""

from tiltcal.cli.main import entry

entry()
