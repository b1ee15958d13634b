"""`python -m navsim`: the navsim command."""

import sys

from navsim.cli import main

sys.exit(main())
