"""`python -m ssp.cli ...`: the same as `fivebar ...`."""

import sys

from ssp.cli import main

sys.exit(main())
