"""`hybridctl doctor`: this machine against what real hardware needs."""

from __future__ import annotations

import click


@click.command("doctor")
def doctor_cmd() -> None:
    """Check this machine for real hardware use."""
    from ..doctor import checks

    bad = 0
    for ok, line in checks():
        click.echo(("ok    " if ok else "check ") + line)
        bad += not ok
    if bad:
        click.echo(f"{bad} item(s) to look at before using real hardware (the simulated rig needs none of them)")
        raise SystemExit(1)
