"""The `hybridctl` command line: one module per command group, each parsing its options and
calling the library; no logic here. Library imports sit inside the commands, so that
`hybridctl --help` does not load numpy, OpenCV or a robot SDK."""

from __future__ import annotations

import sys

import click

from .. import __version__
from .board import emulate, flash_cmd, servo_group, sim_group
from .evaluate import eval_cmd, replay_cmd
from .perception import calibrate_cmd, camera_group, detect_cmd
from .recording import export_cmd, plot_cmd
from .rig import demo_cmd, run_cmd, teach_cmd
from .system import doctor_cmd
from .transport import transport_cmd


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="hybridctl")
def cli() -> None:
    """Teach a hybrid soft-rigid robot once, repeat the skill in new scenes."""


for _command in (
    transport_cmd,
    sim_group,
    emulate,
    flash_cmd,
    servo_group,
    teach_cmd,
    run_cmd,
    demo_cmd,
    eval_cmd,
    replay_cmd,
    detect_cmd,
    calibrate_cmd,
    camera_group,
    plot_cmd,
    export_cmd,
    doctor_cmd,
):
    cli.add_command(_command)


def main() -> None:
    import os

    try:
        cli()
    except Exception as e:  # noqa: BLE001 - the last resort: every input has its own check before this
        if os.environ.get("HYBRIDCTL_DEBUG"):
            raise
        click.echo(
            f"Error: internal error ({type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else ''}). This is a bug in "
            "hybridctl, not in your input: please report it with the command (HYBRIDCTL_DEBUG=1 shows the traceback)",
            err=True,
        )
        raise SystemExit(1) from None
    finally:
        # the AprilTag library's noise, counted while detecting, said once (where it ran)
        tags = sys.modules.get("hybridctl.perception.tags")
        note = tags.LIBRARY_NOISE.summary() if tags is not None else None
        if note:
            click.echo(note, err=True)
