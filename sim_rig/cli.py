"""``sim-rig``: the simulated rig's command line (study, serve, demo, rig-demo)."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Iterable, Sequence

# each sub-command lives in its own module exposing add_parser(subparsers) and run(args) -> int
SUBCOMMANDS = {
    "study": "sim_rig.study_cli",
    "serve": "sim_rig.serve",
    "demo": "sim_rig.demo",
    "rig-demo": "sim_rig.rig_demo",
}
#: one-line help of each, for the listing (``sim-rig --help`` imports none of the modules)
HELP = {
    "study": "offline closed-loop stiction study",
    "serve": "run the simulated rig as a Modbus TCP or RTU slave",
    "demo": "offline demo: kano/undershoot with every compensator",
    "rig-demo": "the whole rig on this machine: slave, broker, controller, an operator "
    "switching compensators over MQTT (= plc-runtime demo)",
}


def build_parser(names: Iterable[str] = SUBCOMMANDS) -> argparse.ArgumentParser:
    """The parser with the full arguments of the sub-commands ``names``; the others are listed
    by name and help only (their modules are not imported)."""
    parser = argparse.ArgumentParser(prog="sim-rig", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    full = set(names)
    for name, module in SUBCOMMANDS.items():
        if name in full:
            importlib.import_module(module).add_parser(sub)
        else:
            sub.add_parser(name, add_help=False, help=HELP[name])
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_in = list(sys.argv[1:] if argv is None else argv)
    # import only the sub-command that runs (serve must start fast; study loads scipy/matplotlib)
    names = [args_in[0]] if args_in and args_in[0] in SUBCOMMANDS else []
    args = build_parser(names).parse_args(args_in)
    module = importlib.import_module(SUBCOMMANDS[args.command])
    return int(module.run(args))


def entry() -> None:
    """The ``sim-rig`` console script (and ``python -m sim_rig.cli``)."""
    from plc_runtime.cli.process import run_as_process

    run_as_process(main)


if __name__ == "__main__":
    entry()
