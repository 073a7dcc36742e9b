"""``python -m tiltcal.cli``."""

import sys

from tiltcal.cli.main import main

sys.exit(main())
