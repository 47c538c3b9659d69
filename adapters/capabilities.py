"""Optional capabilities of a back end, as ``runtime_checkable`` Protocols.

The daemon and the CLI ask ``isinstance(adapter, Capability)`` (or ``issubclass`` on the
class before it is built) instead of comparing adapter names, so a back end from another
package gets the same treatment as a shipped one when it has the same methods.

* :class:`SimulatedCell`: the cell *is* the simulated engine of an engine file, run by
  the back end itself. It takes the campaign's engine, seed, starting point and faults;
  its simulator's steady state is a valid feed-forward source and reference curve.
* :class:`Resumable`: the cell needs its own step after an operator pause (e.g. rearm).
* :class:`LoopbackSimulation`: the back end can put the simulated engine behind its own
  link in this process (an ECU on python-can's virtual bus, an XCP slave on loopback),
  so the whole path runs end to end without a cell.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Protocol, runtime_checkable


@runtime_checkable
class SimulatedCell(Protocol):
    """A back end that runs the simulated engine itself (faults pass through to it)."""

    def inject(self, fault: Any) -> None: ...

    def clear_faults(self) -> None: ...


@runtime_checkable
class Resumable(Protocol):
    """A cell that must be told when a paused campaign goes on."""

    def resume(self) -> None: ...


@runtime_checkable
class LoopbackSimulation(Protocol):
    """A back end that can serve a simulator behind its own link, in this process."""

    @classmethod
    def serve_simulator(cls, simulator: Any, options: Mapping[str, Any],
                        metadata: Mapping[str, Any]) -> tuple[dict[str, Any], Callable[[], None]] | None:
        """Start a simulated peer for ``options`` when they name a loopback/virtual link.

        Returns (the options to build the adapter with, a callable that stops the peer),
        or None when the options name a real cell (then nothing is started).
        """
