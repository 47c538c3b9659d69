"""User-facing errors: shown as one line and exit code 2, never a traceback.

``sweeps``, ``simulator`` and ``adapters`` cannot import cellctl, so each defines its
own error types; ``user_error_types`` collects those that are the user's to fix (a bad
file, a bad option, an unreachable cell) for the CLI.
"""

from __future__ import annotations


class UserError(Exception):
    """A mistake of the user (bad file, bad argument, unreachable cell): one line, exit 2."""


def user_error_types() -> tuple[type[BaseException], ...]:
    types: list[type[BaseException]] = [UserError]
    try:
        from simulator.errors import EngineFileError

        types.append(EngineFileError)
    except ImportError:  # pragma: no cover - package always present once installed
        pass
    try:
        from sweeps.errors import RecordingError, SweepDefinitionError

        types += [SweepDefinitionError, RecordingError]
    except ImportError:  # pragma: no cover
        pass
    try:
        from adapters.base import AdapterConfigError, LinkError

        types += [AdapterConfigError, LinkError]
    except ImportError:  # pragma: no cover
        pass
    return tuple(types)
