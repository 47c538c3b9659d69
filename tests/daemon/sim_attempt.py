"""One sweep attempt on a fresh simulated cell, as the daemon runs it (cellctl.cell)."""

from __future__ import annotations


def run_sim_attempt(tmp_path, camp, definition: dict, name: str = "s", publish=None):
    """(SweepStop, recording metadata or None, engine) of one attempt of ``definition``
    under campaign ``camp`` on a new simulated cell at the sweep's speed."""
    from cellctl.cell import make_run_attempt, open_adapter
    from cellctl.executor import SweepTask
    from cellctl.preflight import limit_config_for, load_engine_for
    from sweeps.recording_io import read_recording

    engine = load_engine_for(camp)
    limits = limit_config_for(camp, engine)
    adapter = open_adapter(camp, "sim", "max", False, float(definition["speed_rpm"]))
    try:
        run = make_run_attempt(adapter, camp, engine, limits, publish or (lambda *a: None), engine_file=engine)
        out = run(SweepTask(name, 1, definition, str(tmp_path / f"{name}.mf4")), lambda: None, lambda *a: None)
    finally:
        adapter.close()
    meta = read_recording(tmp_path / f"{name}.mf4", validate=False)[1] if out.status == "recorded" else None
    return out, meta, engine
