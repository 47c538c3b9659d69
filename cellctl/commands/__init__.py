"""CLI command modules, one per area; importing one attaches its commands to cli_app.

Every module in this package is imported by :func:`register_all`, so adding an
area needs no edit here. Heavy imports belong inside the command functions.
"""

from __future__ import annotations

import importlib
import pkgutil


def register_all() -> None:
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda i: i.name):
        importlib.import_module(f"{__name__}.{info.name}")
