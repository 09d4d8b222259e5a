"""`python -m services.tracker [options]`: the same as `cobotgear tracker [options]`."""

import sys

from services.tracker.cli import register
from services.common_cli import run_module

sys.exit(run_module(register, "tracker", sys.argv[1:]))
