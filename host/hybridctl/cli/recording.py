"""A recording afterwards: `plot` and `export`."""

from __future__ import annotations

import click

from .errors import session_errors


@click.command("plot")
@click.argument("recording", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="PNG (default: next to the recording)")
@session_errors
def plot_cmd(recording: str, output: str | None) -> None:
    """3-D path, top view with tag detections, tendon traces."""
    from ..checks import InputError, check_output, write_failed
    from ..plot import plot_recording
    from .transport import PLOT_SUFFIXES

    out = output or recording.rsplit(".", 1)[0] + ".png"
    try:
        check_output(out, "the plot", [recording], suffixes=PLOT_SUFFIXES)
    except InputError as e:
        raise click.ClickException(str(e)) from None
    try:
        note = plot_recording(recording, out)
    except OSError as e:
        raise click.ClickException(str(write_failed(out, "the plot", e))) from None
    if note:
        click.echo(note, err=True)
    click.echo(f"wrote {out}")


@click.command("export")
@click.argument("recording", type=click.Path(exists=True, dir_okay=False))
@click.option("--csv", "csv_path", required=True, type=click.Path(dir_okay=False))
@session_errors
def export_cmd(recording: str, csv_path: str) -> None:
    """A recording's demonstration as CSV (t,x,y,z,qx,qy,qz,qw,l1,l2)."""
    from ..checks import InputError, check_output, write_failed
    from ..demos import export_csv

    try:
        check_output(csv_path, "the CSV", [recording], suffixes=[".csv"])
    except InputError as e:
        raise click.ClickException(str(e)) from None
    try:
        n, note = export_csv(recording, csv_path)
    except OSError as e:
        raise click.ClickException(str(write_failed(csv_path, "the CSV", e))) from None
    if note:
        click.echo(note, err=True)
    click.echo(f"wrote {csv_path}: {n} samples")
