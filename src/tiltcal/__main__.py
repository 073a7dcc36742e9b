"""``python -m tiltcal``: the command line (as ``tiltcal``)."""

import sys

from tiltcal.cli.main import main

sys.exit(main())
