"""``plc-runtime`` with TCP_NODELAY on its MQTT client socket: a bench variant of the service.

The shipped :class:`plc_runtime.mqtt.MqttInterface` builds its ``aiomqtt.Client`` without socket
options, so Nagle's algorithm is on: a small write (e.g. the ``state`` publish at the scan
boundary) that follows a not yet acknowledged one (the PUBACK of the command) waits for the
broker's delayed ACK, up to 40 ms on Linux. This wrapper makes ``TCP_NODELAY`` the default socket
option of every ``aiomqtt.Client`` in the process and then runs the unchanged CLI, so section 4
can measure the service with and without it (``python -m bench.service_nodelay run --config F``).
"""

from __future__ import annotations

import socket
import sys
from typing import Any

import aiomqtt

NODELAY = (socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def install() -> None:
    """Make TCP_NODELAY the default ``socket_options`` of ``aiomqtt.Client``."""
    original = aiomqtt.Client.__init__

    def init(self: aiomqtt.Client, *args: Any, **kwargs: Any) -> None:
        if kwargs.get("socket_options") is None:
            kwargs["socket_options"] = [NODELAY]
        original(self, *args, **kwargs)

    setattr(aiomqtt.Client, "__init__", init)  # noqa: B010


def main() -> int:
    install()
    from plc_runtime.cli import main as cli_main

    return cli_main()


if __name__ == "__main__":
    sys.exit(main())
