"""Operator HMI in the browser (issue 10): see :mod:`plc_runtime.hmi.server` and docs/hmi.md."""

from .server import HmiServer

__all__ = ["HmiServer"]
