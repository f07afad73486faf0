"""``sim-rig``: the simulated rig's command line (study, serve, demo)."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# each sub-command lives in its own module exposing add_parser(subparsers) and run(args) -> int
SUBCOMMANDS = {
    "study": "sim_rig.study_cli",
    "serve": "sim_rig.serve",
    "demo": "sim_rig.demo",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sim-rig", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, module_name in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    module = importlib.import_module(SUBCOMMANDS[args.command])
    return int(module.run(args))


if __name__ == "__main__":
    sys.exit(main())
