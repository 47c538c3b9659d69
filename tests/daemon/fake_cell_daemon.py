"""A daemon subprocess on the fake cell (see fakes.py): crash and operator tests kill it freely.

usage: python -m tests.daemon.fake_cell_daemon STATE_DIR PORT SWEEP_S [--no-worker]
"""

import sys
from pathlib import Path

from cellctl.daemon import Daemon
from tests.daemon.fakes import FakeCell, fake_analyze, fake_campaign


def main() -> None:
    state_dir, port, sweep_s = Path(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    worker = "--no-worker" not in sys.argv
    camp = fake_campaign(state_dir, port, in_process_worker=worker, speeds=(2000, 2500, 3000, 3500))
    cell = FakeCell(sweep_s=sweep_s)
    d = Daemon(camp, run_attempt=cell.run_attempt, probe=cell.probe, analyze=fake_analyze,
               on_update=lambda k, m, data: print(f"{k}: {m}", flush=True))
    d.prepare()
    outcome = d.run()
    print(f"OUTCOME {outcome}", flush=True)


if __name__ == "__main__":
    main()
