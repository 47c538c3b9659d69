"""Shared by the console tests that attack or load a live cell."""

from __future__ import annotations

import pytest


def expect(condition, message: str) -> None:
    """Fail with the message only: no traceback to format (pytest parsing source while the
    console's server thread prints a traceback trips a CPython 3.11 AST bug, INTERNALERROR)."""
    if not condition:
        pytest.fail(message, pytrace=False)
