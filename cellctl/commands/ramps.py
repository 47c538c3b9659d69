"""``cellctl ramps STATE_DIR``: the ramp search's account of an auto campaign (docs/ramp-search.md)."""

from __future__ import annotations

from pathlib import Path

import typer

from cellctl.cli_app import app


@app.command("ramps")
def ramps_cmd(state_dir: Path = typer.Argument(..., help="state directory of a campaign with ramp_s = \"auto\""),
              as_json: bool = typer.Option(False, "--json", help="the rows as JSON")) -> None:
    """Per auto speed: chosen ramp [s] and why, search sweeps, cell time with the search, the
    thesis's fixed plan (300 s below 2000 rpm, 120 s above) and the final curve's score."""
    import json

    from rich.console import Console

    from cellctl.campaign import parse_campaign
    from cellctl.errors import UserError
    from cellctl.journal import Journal
    from cellctl.preflight import planned_settle_s
    from cellctl.ramp_search_table import print_ramp_table, ramp_rows

    j = Journal.open(state_dir, readonly=True)
    c = j.campaign()
    if c is None:
        raise UserError(f"{state_dir}: no campaign in this journal yet")
    camp = parse_campaign(c.campaign_toml, source="campaign.toml")
    settle, est = planned_settle_s(camp), camp.sweeps.auto_ramp.estimate
    if as_json:
        print(json.dumps(ramp_rows(j, settle, est)))
        return
    if not print_ramp_table(j, Console(), settle, est):
        raise UserError(f"{state_dir}: campaign {c.name} has no speed with ramp_s = \"auto\"")
