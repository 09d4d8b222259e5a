import argparse
import sys

from services.controller.cli import register

parser = argparse.ArgumentParser(prog="python -m services.controller")
register(parser.add_subparsers(dest="command", required=True))
args = parser.parse_args(["controller", *sys.argv[1:]])
sys.exit(args.func(args))
