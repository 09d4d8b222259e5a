"""`python -m services.controller [options]`: the same as `cobotgear controller [options]`."""

import sys

from services.controller.cli import register
from services.common_cli import run_module

sys.exit(run_module(register, "controller", sys.argv[1:]))
