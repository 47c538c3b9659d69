"""XCP: the cell's ECU through ASAM XCP, on Ethernet (UDP/TCP) or CAN, described by its A2L.

``XcpAdapter`` is the master (on pyxcp), configured by a cell file
(:mod:`adapters.xcp.cellfile`); ``serve_simulated_ecu`` puts the simulated engine behind
an XCP slave (:mod:`adapters.xcp.ecu`, :mod:`adapters.xcp.slave`) on loopback UDP or a
python-can bus, with the A2L it describes (:mod:`adapters.xcp.a2l`).
"""

from __future__ import annotations

__all__ = ["XcpAdapter", "serve_simulated_ecu"]


def __getattr__(name: str):  # lazy: pyxcp loads only when a master is built
    if name == "XcpAdapter":
        from adapters.xcp.adapter import XcpAdapter

        return XcpAdapter
    if name == "serve_simulated_ecu":
        from adapters.xcp.serve import serve_simulated_ecu

        return serve_simulated_ecu
    raise AttributeError(name)
