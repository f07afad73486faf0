"""Shared test set-up."""

from __future__ import annotations

import logging

# pymodbus logs every frame at DEBUG; keep test output readable
logging.getLogger("pymodbus").setLevel(logging.WARNING)
