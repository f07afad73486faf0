"""``plc-runtime``: the controller's command line."""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: the sub-commands and their one-line help. Only the sub-command that runs gets its full
#: parser (its module and what it imports load then: ``run`` and ``tune`` need the runtime,
#: ``diagnose`` only numpy), so ``plc-runtime diagnose`` and ``--help`` start fast.
COMMANDS = {
    "run": "run the control loop against an I/O device",
    "probe": "read a module's configured registers once, print raw/scaled values and the level",
    "check-config": "validate a configuration file with the same overrides as run, print what "
    "would run",
    "tune": "tune a compensator online by DE on the live loop (thesis 8.3)",
    "diagnose": "diagnose valve stiction from a recording (SP, PV, OP)",
    "demo": "the whole rig on this machine (= sim-rig rig-demo; see its --help)",
}


def _add_run(sub: Any) -> None:
    from plc_runtime.cli.args import add_service_args

    run = sub.add_parser("run", help=COMMANDS["run"])
    add_service_args(run)
    run.add_argument("--config", type=Path, help="service configuration (TOML)")
    run.add_argument(
        "--duration",
        type=float,
        default=None,
        help="stop after this many simulated seconds (default: run until Ctrl-C)",
    )
    run.add_argument("--json", action="store_true", help="print the final report as JSON")


def _add_probe(sub: Any) -> None:
    from plc_runtime.cli.args import add_io_args, parse_modbus_address

    probe = sub.add_parser("probe", help=COMMANDS["probe"])
    probe.add_argument(
        "--modbus",
        type=parse_modbus_address,
        default=None,
        metavar="HOST:PORT",
        help="the module over Modbus TCP",
    )
    add_io_args(probe)
    probe.add_argument("--config", type=Path, help="take [modbus] from this configuration")
    probe.add_argument(
        "--write-ma", type=float, default=None, metavar="X", help="write X mA to the output once"
    )
    probe.add_argument("--timeout", type=float, default=None, help="per-request timeout, s")
    probe.add_argument("--json", action="store_true", help="print the findings as JSON")


def _add_check(sub: Any) -> None:
    from plc_runtime.cli.args import add_service_args

    check = sub.add_parser("check-config", help=COMMANDS["check-config"])
    check.add_argument("file", type=Path, nargs="?", help="configuration (TOML); none: defaults")
    add_service_args(check)


def _add_tune(sub: Any) -> None:
    from plc_runtime.cli.tune import add_tune_parser

    add_tune_parser(sub)


def _add_diagnose(sub: Any) -> None:
    from plc_runtime.cli.diagnose import add_diagnose_parser

    add_diagnose_parser(sub)


def _add_demo(sub: Any) -> None:
    # listed for --help; main() hands it to sim-rig rig-demo before parsing
    sub.add_parser("demo", add_help=False, help=COMMANDS["demo"])


_ADDERS = {
    "run": _add_run,
    "probe": _add_probe,
    "check-config": _add_check,
    "tune": _add_tune,
    "diagnose": _add_diagnose,
    "demo": _add_demo,
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser; with ``only``, just that sub-command gets its arguments (the others are
    listed by name and help, for ``--help`` and the error message)."""
    parser = argparse.ArgumentParser(prog="plc-runtime", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, add in _ADDERS.items():
        if only is None or name == only:
            add(sub)
        else:
            sub.add_parser(name, add_help=False, help=COMMANDS[name])
    return parser


def _cmd_run(args: argparse.Namespace) -> int:
    from plc_runtime.cli.args import service_config
    from plc_runtime.control.recorder import RecordingError
    from plc_runtime.service.app import run_service
    from plc_runtime.service.config import ConfigError

    try:
        config = service_config(args, args.config)
    except ConfigError as exc:
        for line in exc.errors:
            print(f"plc-runtime: config error: {line}", file=sys.stderr)
        return 2
    scans = None if args.duration is None else round(args.duration / config.runtime.period_s)
    try:
        report = run_service(config, scans)
    except RecordingError as exc:
        print(f"plc-runtime: {exc}", file=sys.stderr)
        return 2
    if args.json:
        from plc_runtime.strict_json import dumps

        print(dumps(report, indent=2))
    else:
        _print_report(report)
    if report.get("recording_error"):
        print(f"plc-runtime: the recording failed: {report['recording_error']}", file=sys.stderr)
        return 1
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from plc_runtime.cli.args import service_config
    from plc_runtime.service.config import ConfigError, effective_config_json

    try:
        config = service_config(args, args.file)
    except ConfigError as exc:
        if exc.unreadable:  # not TOML at all (or nested too deeply to read): one line, exit 2
            print(f"plc-runtime check-config: {exc.errors[0]}", file=sys.stderr)
            return 2
        print(f"{args.file or 'configuration'}: {len(exc.errors)} error(s)", file=sys.stderr)
        for line in exc.errors:
            print(f"  {line}", file=sys.stderr)
        return 1
    print(effective_config_json(config))
    return 0


def _cmd_probe(args: argparse.Namespace) -> int:
    from plc_runtime.cli.args import io_overrides
    from plc_runtime.cli.probe import run_probe
    from plc_runtime.service.config import ConfigError, load_config

    if args.modbus is not None and args.serial is not None:
        print(
            "plc-runtime probe: give --modbus HOST:PORT or --serial PORT, not both", file=sys.stderr
        )
        return 2
    modbus: dict[str, Any] = io_overrides(args)
    if args.modbus is not None:
        modbus.update(transport="tcp", host=args.modbus[0], port=args.modbus[1])
    if args.timeout is not None:
        modbus["timeout_s"] = args.timeout
    try:
        config = load_config(args.config, **({"modbus": modbus} if modbus else {}))
    except ConfigError as exc:
        for line in exc.errors:
            print(f"plc-runtime probe: config error: {line}", file=sys.stderr)
        return 2
    return run_probe(config.modbus, args.write_ma, args.json)


def _print_report(report: dict[str, Any]) -> None:
    h, k = report["health"], report["kpi"]
    print(
        f"scans {h['scans']:.0f}, overruns {h['overruns']:.0f}, lateness p50/p99/max "
        f"{h['lateness_p50_ms']:.3f}/{h['lateness_p99_ms']:.3f}/{h['lateness_max_ms']:.3f} ms, "
        f"read errors {h['read_errors']}, write errors {h['write_errors']}, "
        f"bad-quality scans {h['bad_quality_scans']}, alarms {h['alarms'] or 'none'}"
    )
    if "io_round_trip_p50_ms" in h:
        print(
            f"I/O round trip (read + write) p50/p99/max {h['io_round_trip_p50_ms']:.3f}/"
            f"{h['io_round_trip_p99_ms']:.3f}/{h['io_round_trip_max_ms']:.3f} ms"
        )
    if k:
        print(
            f"last {k['samples']:.0f} scans: ISE {k['ise']:.4f} cm², Var {k['var']:.4f} cm², "
            f"max_e {k['max_e']:.3f} cm, E {k['energy']:.0f} %², stem movements "
            f"{k['stem_movements']:.0f}, stem travel {k['stem_travel']:.1f} %"
        )
    if report["record"]:
        print(f"recording: {report['record']}")


def main(argv: Sequence[str] | None = None) -> int:
    args_in = list(sys.argv[1:] if argv is None else argv)
    if args_in[:1] == ["demo"]:
        return _cmd_demo(args_in[1:])
    only = args_in[0] if args_in and args_in[0] in COMMANDS else ""
    args = build_parser(only).parse_args(args_in)
    if args.command == "run":
        return _cmd_run(args)
    if args.command == "check-config":
        return _cmd_check(args)
    if args.command == "probe":
        return _cmd_probe(args)
    if args.command == "tune":
        from plc_runtime.cli.tune import run_tune

        return run_tune(args)
    if args.command == "diagnose":
        from plc_runtime.cli.diagnose import run_diagnose

        return run_diagnose(args)
    return 2


def _cmd_demo(argv: list[str]) -> int:
    """``plc-runtime demo ARGS`` is ``sim-rig rig-demo ARGS``, run in place of this process: the
    demo is the simulator's, and the production package never imports it."""
    if importlib.util.find_spec("sim_rig") is None:
        print("plc-runtime demo needs the simulated rig (package sim_rig)", file=sys.stderr)
        return 2
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, [sys.executable, "-m", "sim_rig.cli", "rig-demo", *argv])


def entry() -> None:
    """The ``plc-runtime`` console script (and ``python -m plc_runtime.cli``)."""
    from plc_runtime.cli.process import run_as_process

    run_as_process(main)


if __name__ == "__main__":
    entry()
