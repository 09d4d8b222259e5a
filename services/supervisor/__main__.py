import argparse
import sys

from services.supervisor.cli import register

parser = argparse.ArgumentParser(prog="python -m services.supervisor")
register(parser.add_subparsers(dest="command", required=True))
args = parser.parse_args(["supervisor", *sys.argv[1:]])
sys.exit(args.func(args))
