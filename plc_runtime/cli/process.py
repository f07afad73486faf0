"""A command line's ``main`` run as the whole process (the console scripts, ``python -m``)."""

from __future__ import annotations

import gc
from collections.abc import Callable
from typing import NoReturn


def run_as_process(main: Callable[[], int]) -> NoReturn:
    """Exit with ``main()``'s status, skipping the interpreter's last full garbage collection.

    At exit CPython collects every object still alive; after ``sim-rig study --table`` (numba's
    type system, the runs' results) that took 0.4-0.6 s of a 5 s command (measured with
    py-spy: ``gc_collect_main`` with no Python frame). :func:`gc.freeze` moves the survivors to
    the permanent generation, which that collection skips; the operating system frees the
    memory. Files are closed and atexit handlers run as before. Only for a process that ends
    here: a test that calls ``main()`` in its own process keeps its collector."""
    code = main()
    gc.freeze()
    raise SystemExit(code)
