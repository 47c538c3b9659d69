"""Start the simulated ECU on a transport: ``serve_simulated_ecu(sim, "udp/127.0.0.1:5555")``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from adapters.xcp import servers
from adapters.xcp.ecu import BYPASS_TIMEOUT_S, SimulatedEcu

DEFAULT_CAN_ID_MASTER, DEFAULT_CAN_ID_SLAVE = 0x7E0, 0x7E1


@dataclass
class ServedEcu:
    ecu: SimulatedEcu
    server: Any
    endpoint: str

    def stop(self) -> None:
        self.ecu.stop()
        self.server.stop()


def serve_simulated_ecu(simulator: Any, listen: str, control_period_s: float = 0.01, pace: str | float = "max",
                        bypass_timeout_s: float = BYPASS_TIMEOUT_S, can_id_master: int = DEFAULT_CAN_ID_MASTER,
                        can_id_slave: int = DEFAULT_CAN_ID_SLAVE, bus: Any = None,
                        key_secret: bytes | None = None) -> ServedEcu:
    """Serve ``simulator`` as an XCP slave and start its clock.

    Parameters
    ----------
    simulator : an EngineSimulator, already reset to the starting point.
    listen : ``udp/HOST:PORT`` (port 0: any free one; ``endpoint`` says which), or
        ``can/INTERFACE:CHANNEL`` (e.g. ``can/virtual:cell0``).
    control_period_s, pace, bypass_timeout_s : see :class:`adapters.xcp.ecu.SimulatedEcu`.
    can_id_master, can_id_slave : XCP on CAN identifiers (bit 31: extended).
    bus : an open python-can bus to serve on instead of opening one.
    key_secret : protect calibration and DAQ by seed and key (:mod:`adapters.xcp.seedkey`).
    """
    from adapters.base import LinkError

    if listen.lower().startswith("can/"):
        interface, _, channel = listen[4:].partition(":")
        if not interface or not channel:
            raise LinkError(f"--listen {listen!r}: expected can/INTERFACE:CHANNEL, e.g. can/virtual:cell0")
        ecu = SimulatedEcu(simulator, servers.CAN_MAX_CTO, servers.CAN_MAX_DTO, control_period_s=control_period_s,
                           pace=pace, bypass_timeout_s=bypass_timeout_s, key_secret=key_secret)
        server = servers.CanServer(ecu.handle, can_id_master, can_id_slave, interface=interface, channel=channel,
                                   bus=bus)
        endpoint = listen
    else:
        _, host, port = servers.parse_listen(listen)
        ecu = SimulatedEcu(simulator, servers.UDP_MAX_CTO, servers.UDP_MAX_DTO, control_period_s=control_period_s,
                           pace=pace, bypass_timeout_s=bypass_timeout_s, key_secret=key_secret)
        server = servers.UdpServer(ecu.handle, host, port)
        endpoint = f"udp/{server.address[0]}:{server.address[1]}"
    ecu.send = server.send
    server.start()
    ecu.start()
    return ServedEcu(ecu, server, endpoint)
