"""Argument parsing shared by the services' command lines (parsing only; no service logic)."""

from __future__ import annotations

import argparse

from common.cell import CellConfig, load_cell
from services.runtime import ZenohConfig


def add_common(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("cell and network")
    g.add_argument("--cell-file", help="the cell's wiring (TOML, e.g. deploy/cell.toml)")
    g.add_argument("--cell", default=None, help="cell id (default cell0)")
    g.add_argument("--robots", type=int, default=None, help="robots in a local cell (default 1)")
    g.add_argument("--hands", type=int, default=None, help="hands in a local cell (default 1)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable)")
    g.add_argument("--zenoh-mode", choices=["peer", "client"], default="peer")
    g.add_argument("--zenoh-config", default=None, help="a zenoh JSON5 config file (TLS, ACL)")
    g.add_argument("--log-level", default="INFO")


def cell_from_args(args: argparse.Namespace) -> CellConfig:
    if args.cell_file:
        cell = load_cell(args.cell_file)
        if args.cell:
            cell = CellConfig(args.cell, cell.robots, cell.hands, cell.endpoint)
        return cell
    return CellConfig.local(args.robots or 1, 1 if args.hands is None else args.hands,
                            cell=args.cell or "cell0")


def zenoh_from_args(args: argparse.Namespace) -> ZenohConfig:
    return ZenohConfig(args.zenoh_mode, tuple(args.connect), tuple(args.listen), args.zenoh_config)
