"""A daemon subprocess running an auto-ramp campaign on the fake cell (crash tests kill it).

usage: python -m tests.daemon.fake_auto_daemon STATE_DIR PORT SWEEP_S
"""

import sys
from pathlib import Path

from cellctl.daemon import Daemon
from tests.daemon.auto_ramp_fakes import auto_campaign, converging_analyze
from tests.daemon.fakes import FakeCell


def main() -> None:
    state_dir, port, sweep_s = Path(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    camp = auto_campaign(state_dir, port, cams=((10, 10), (20, 10)))
    cell = FakeCell(sweep_s=sweep_s)
    d = Daemon(camp, run_attempt=cell.run_attempt, probe=cell.probe, analyze=converging_analyze,
               on_update=lambda k, m, data: print(f"{k}: {m}", flush=True))
    d.prepare()
    print(f"OUTCOME {d.run()}", flush=True)


if __name__ == "__main__":
    main()
