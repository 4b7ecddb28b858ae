"""`python -m fivebar.ssp.cli ...`: the same as `fivebar ...`."""

import sys

from fivebar.ssp.cli import main

sys.exit(main())
