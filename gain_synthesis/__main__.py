"""``python -m gain_synthesis synthesize|analyze``."""

import sys

from gain_synthesis.cli import main

sys.exit(main())
