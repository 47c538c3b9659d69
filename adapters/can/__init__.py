"""The cell on a CAN bus: python-can for the bus, cantools and ``adapters/cellctl.dbc`` for the frames.

``CanAdapter`` is the host side (cellctl), ``CanGateway`` the simulated ECU that puts
the simulator behind the bus; ``layout`` is the one schema the DBC is generated from.
"""

from __future__ import annotations

__all__ = ["CanAdapter", "CanGateway"]


def __getattr__(name: str):  # lazy, so `python -m adapters.can.layout` imports nothing else
    if name == "CanAdapter":
        from adapters.can.adapter import CanAdapter

        return CanAdapter
    if name == "CanGateway":
        from adapters.can.gateway import CanGateway

        return CanGateway
    raise AttributeError(name)
