"""`python -m services.supervisor [options]`: the same as `cobotgear supervisor [options]`."""

import sys

from services.supervisor.cli import register
from services.common_cli import run_module

sys.exit(run_module(register, "supervisor", sys.argv[1:]))
