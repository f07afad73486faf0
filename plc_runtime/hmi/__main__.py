"""``python -m plc_runtime.hmi``: the HMI on its own, for a rig reached through a broker.

The service normally runs :class:`~plc_runtime.hmi.HmiServer` in its own process; since the HMI
only talks MQTT, it can also run anywhere the broker is reachable (the recordings folder must
then be the service's, e.g. a shared mount, for the download links to work).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from ..logging_setup import configure_logging
from ..mqtt import MqttConfig
from .server import HmiServer


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m plc_runtime.hmi", description=__doc__)
    p.add_argument("--broker", default="127.0.0.1:1883", metavar="HOST:PORT")
    p.add_argument("--rig-id", default="rig1")
    p.add_argument("--base-topic", default="tankrig")
    p.add_argument(
        "--username",
        default=os.environ.get("TANKRIG_MQTT_USERNAME"),
        help="MQTT (and HMI) user; default $TANKRIG_MQTT_USERNAME",
    )
    p.add_argument("--recordings-dir", type=Path, default=Path("recordings"))
    p.add_argument("--host", default="127.0.0.1", help="HTTP bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="HTTP port (default 8080)")
    p.add_argument("--log-level", default="info")
    return p


async def _serve(args: argparse.Namespace) -> None:
    host, _, port = args.broker.rpartition(":")
    config = MqttConfig(
        host=host or "127.0.0.1",
        port=int(port),
        rig_id=args.rig_id,
        base_topic=args.base_topic,
        username=args.username,
        password=os.environ.get("TANKRIG_MQTT_PASSWORD"),
        recordings_dir=args.recordings_dir,
    )
    server = HmiServer(config, args.host, args.port)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    await server.start()
    print(f"HMI: {server.url}", flush=True)
    try:
        await stop.wait()
    finally:
        await server.stop()


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging(args.log_level)
    try:
        asyncio.run(_serve(args))
    except (ValueError, OSError) as exc:
        print(f"hmi: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
