"""A zenoh gateway process serving the fake simulator (plumbing tests without numba start-up).

    python -m tests.adapters.zenoh_fake_gateway --listen tcp/127.0.0.1:PORT --cell-id ID
"""

from __future__ import annotations

import argparse
import signal
import sys

from adapters.zenoh_gateway import ZenohGateway
from tests.adapters.fake_sim import FakeFault, FakeSimulator


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--listen", required=True)
    ap.add_argument("--cell-id", required=True)
    ap.add_argument("--pace", default="max")
    args = ap.parse_args()
    gw = ZenohGateway(FakeSimulator(seed=1), cell_id=args.cell_id, listen=[args.listen], pace=args.pace,
                      actuators_factory=lambda c: c, fault_factory=lambda d: FakeFault(**d),
                      metadata={"idle_speed_rpm": 900.0, "idle_throttle_deg": 1.5})
    signal.signal(signal.SIGTERM, lambda *a: gw.stop())
    gw.serve(ready=lambda: (print("ready", flush=True), sys.stdout.flush()))


if __name__ == "__main__":
    main()
