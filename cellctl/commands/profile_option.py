"""The ``--profile`` option of the commands that run the simulated engine.

``cell`` (the default wherever a user plans from the result) adds what a real test cell
adds; ``ideal`` is the thesis's simulation chapter (see ``docs/simulated-cell.md``).
"""

from __future__ import annotations

from cellctl.errors import UserError

PROFILE_HELP = ("simulated engine's realism: cell (slow walls, coolant, catalyst, ECU "
                "enrichment, sensor drift: what a real test cell adds; default) | ideal "
                "(the thesis's simulation chapter)")


def parse_profile(text: str) -> str:
    """The profile name, or a one-line error naming the valid ones."""
    from simulator.engine_file import PROFILES

    name = (text or "").strip().lower()
    if name not in PROFILES:
        raise UserError(f"--profile must be one of {', '.join(PROFILES)}, not {text!r}")
    return name
