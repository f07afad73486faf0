"""``python -m plc_runtime.cli``: the same as the ``plc-runtime`` command."""

from plc_runtime.cli.main import entry

entry()
