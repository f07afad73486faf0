"""``plc-runtime``: the controller's command line."""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from drivers.modbus_io import ModbusIOConfig, ModbusIODevice

from .logging_setup import configure_logging
from .recorder import Recorder
from .runtime import BlockSpec, Controller, RuntimeConfig
from .scheduler import ClockMode


def parse_value(raw: str) -> Any:
    raw = raw.strip()
    if raw.startswith("[") and raw.endswith("]"):
        return [float(x) for x in raw[1:-1].split(",") if x.strip()]
    if raw.lower() in ("true", "false"):
        return raw.lower() == "true"
    try:
        return float(raw)
    except ValueError:
        return raw


def parse_block(text: str) -> BlockSpec:
    """``NAME`` or ``NAME:k=v,k=v`` (lists in brackets: ``de_fir:weights=[5,5,-4.3,1.4]``)."""
    name, _, rest = text.partition(":")
    params: dict[str, Any] = {}
    depth, start, items = 0, 0, []
    for i, ch in enumerate(rest):
        depth += ch == "["
        depth -= ch == "]"
        if ch == "," and depth == 0:
            items.append(rest[start:i])
            start = i + 1
    if rest:
        items.append(rest[start:])
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise argparse.ArgumentTypeError(f"expected k=v in {text!r}, got {item!r}")
        try:
            params[key.strip()] = parse_value(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"bad list in {item!r}") from None
    if not name.strip():
        raise argparse.ArgumentTypeError(f"missing block name in {text!r}")
    return BlockSpec(name=name.strip(), params=params)


def parse_hostport(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return (host or "127.0.0.1"), int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="plc-runtime", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the control loop against an I/O device")
    run.add_argument("--modbus", type=parse_hostport, default=("127.0.0.1", 5020),
                     metavar="HOST:PORT", help="I/O device (default 127.0.0.1:5020)")
    run.add_argument("--clock", default="realtime", help="realtime | scaled:N | lockstep")
    run.add_argument("--duration", type=float, default=None,
                     help="stop after this many simulated seconds (default: run until Ctrl-C)")
    run.add_argument("--period", type=float, default=0.2, help="scan period, s (default 0.2)")
    run.add_argument("--setpoint", type=float, default=15.0, help="level set-point, cm")
    run.add_argument("--stiction", type=parse_block, default=BlockSpec(),
                     metavar="NAME:k=v,...", help="soft stiction, e.g. kano:S=45,J=15")
    run.add_argument("--compensator", type=parse_block, default=BlockSpec(),
                     metavar="NAME:k=v,...",
                     help="compensator, e.g. knocker:a=30,tau_s=3.3,period_s=6.67")
    run.add_argument("--record", type=Path, help="record every scan to this CSV file")
    run.add_argument("--json", action="store_true", help="print the final report as JSON")
    run.add_argument("--log-level", default="info")
    return parser


async def _run(args: argparse.Namespace) -> dict[str, Any]:
    ClockMode.parse(args.clock)
    config = RuntimeConfig(period_s=args.period, clock=args.clock, setpoint_cm=args.setpoint,
                           stiction=args.stiction, compensator=args.compensator)
    host, port = args.modbus
    io = ModbusIODevice(ModbusIOConfig(host=host, port=port))
    recorder = Recorder(args.record) if args.record else None
    controller = Controller(io, config, recorder)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, controller.stop)
    await io.connect()
    scans = None if args.duration is None else round(args.duration / args.period)
    try:
        await controller.run(scans)
    finally:
        await controller.shutdown()
        await io.close()
    return {"state": controller.state(), "health": controller.health(),
            "kpi": controller.kpi(), "record": str(args.record) if args.record else None}


def _print_report(report: dict[str, Any]) -> None:
    h, k = report["health"], report["kpi"]
    print(f"scans {h['scans']:.0f}, overruns {h['overruns']:.0f}, lateness p50/p99/max "
          f"{h['lateness_p50_ms']:.3f}/{h['lateness_p99_ms']:.3f}/{h['lateness_max_ms']:.3f} ms, "
          f"read errors {h['read_errors']}, write errors {h['write_errors']}, "
          f"bad-quality scans {h['bad_quality_scans']}, alarms {h['alarms'] or 'none'}")
    if k:
        print(f"last {k['samples']:.0f} scans: ISE {k['ise']:.4f} cm², Var {k['var']:.4f} cm², "
              f"max_e {k['max_e']:.3f} cm, E {k['energy']:.0f} %², stem movements "
              f"{k['stem_movements']:.0f}, stem travel {k['stem_travel']:.1f} %")
    if report["record"]:
        print(f"recording: {report['record']}")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging(args.log_level)
    try:
        report = asyncio.run(_run(args))
    except ValueError as exc:
        print(f"plc-runtime: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_report(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
