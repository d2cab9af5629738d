"""Teach and run on a rig (hardware or --sim), and the demo on the simulated rig."""

from __future__ import annotations

from typing import Any

import click

from .errors import session_errors
from .params import SPEED, Finite


def _rig_options(fn):
    for opt in reversed(
        [
            click.option(
                "--task",
                "task_name",
                required=True,
                help="task TOML, or an example: stack, pull, dynamic_grasp, narrow, pick_place",
            ),
            click.option("--sim", is_flag=True, help="the simulated rig: emulated board, simulated Panda, synthetic camera"),
            click.option(
                "--runtime",
                type=click.Choice(["cpython", "micropython"]),
                default="micropython",
                show_default=True,
                help="with --sim: the interpreter that runs the firmware",
            ),
            click.option("--board", "board_port", help="the board's serial port (hardware)"),
            click.option("--robot", "robot_host", help="the arm (hardware): a Panda's ADDRESS, or fr3:ADDRESS for an FR3"),
            click.option("--camera", default="realsense", show_default=True, help="realsense, or playback:FILE (hardware)"),
            click.option("--calibration", default="hand_eye.json", show_default=True, help="ee_T_cam from `hybridctl calibrate`"),
            click.option("--seed", type=int, default=1, show_default=True, help="with --sim: the random scene"),
        ]
    ):
        fn = opt(fn)
    return fn


def _live_option(fn):
    return click.option(
        "--live",
        "live",
        is_flag=False,
        flag_value="127.0.0.1:8765",
        default=None,
        metavar="[HOST:PORT]",
        help="watch it in Foxglove as it happens (127.0.0.1:8765 when given bare; needs hybridctl[live])",
    )(fn)


class _Live:
    """Open the live view for a rig (or nothing without --live); closed on exit."""

    def __init__(self, rig, address: str | None) -> None:
        self.rig, self.address = rig, address
        self.view: Any = None

    def __enter__(self):
        if self.address is None:
            return None
        from ..live import LiveError, LiveView

        try:
            view = LiveView(self.address)
        except LiveError as e:
            raise click.ClickException(str(e)) from None
        view.tag_sizes = dict(self.rig.task.sizes)
        view.table_z = float(self.rig.task.table_z or 0.0)
        if hasattr(self.rig, "live_scene"):  # the physics rig: its arm and objects in the scene
            view.world = self.rig.live_scene()
        self.view = self.rig.live = view
        click.echo(
            f"live view: open Foxglove, 'Open connection', Foxglove WebSocket, {view.url} "
            "(layout: tools/hybridctl.foxglove-layout.json)",
            err=True,
        )
        return view

    def __exit__(self, *exc) -> None:
        if self.view is not None:
            self.rig.live = None
            self.view.close()


def _check_recording(output: str, inputs: tuple = (), force: bool = False, interactive: bool = False) -> None:
    """Before the rig opens: the recording can be written, and an existing one is replaced
    only with --force or a yes (asked now, not after recording)."""
    import os

    from ..checks import InputError, check_output

    try:
        check_output(output, "the recording", inputs, suffixes=[".mcap"])
        if os.path.exists(output) and not force:
            if not (interactive and click.confirm(f"{output} exists: replace it?", default=False)):
                check_output(output, "the recording", replace=False)
    except InputError as e:
        raise click.ClickException(str(e)) from None


def _open_rig(task_name, sim, runtime, board_port, robot_host, camera, calibration, seed, scene="demo"):
    from ..devices import open_rig
    from ..task import load

    task = load(task_name)
    return task, open_rig(task, sim, runtime, board_port, robot_host, camera, calibration, seed, scene)


@click.command("teach")
@_rig_options
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="the recording to write (.mcap)")
@click.option(
    "--max-s", type=Finite(1.0, 7200.0, "s"), default=300.0, show_default=True, help="stop after this long at the latest"
)
@click.option("--yes", is_flag=True, help="keep the recording without asking")
@click.option("--force", is_flag=True, help="replace OUTPUT if it exists (else: asked before recording, or refused)")
@_live_option
@session_errors
def teach_cmd(
    task_name, sim, runtime, board_port, robot_host, camera, calibration, seed, output, max_s, yes, force, live
) -> None:
    """Record one demonstration: source keypoints, then poses, tendons and tags at 50 Hz.

    On hardware: move the arm by hand, pull the tendons with the buttons; stop with Enter
    or by holding buttons 1 and 3 together for a second. With --sim a virtual
    demonstrator plays the task's [sim] steps."""
    import os
    import sys
    import threading

    from ..teach import teach

    _check_recording(output, force=force or yes, interactive=sys.stdin.isatty())
    task, rig = _open_rig(task_name, sim, runtime, board_port, robot_host, camera, calibration, seed)
    stop = threading.Event()
    with rig, _Live(rig, live):
        dem = rig.demonstrator()
        if not sim and sys.stdin.isatty():

            def wait_enter() -> None:
                sys.stdin.readline()
                stop.set()

            threading.Thread(target=wait_enter, daemon=True).start()
            click.echo("teaching: move the arm; Enter (or buttons 1+3 held) to stop", err=True)
        try:
            res = teach(rig, output, dem, max_s=max_s, status=lambda s: click.echo("\r" + s, nl=False, err=True), stop=stop)
        except KeyboardInterrupt:
            click.echo(f"\ninterrupted: the recording {output} was finalised and is readable", err=True)
            raise SystemExit(130) from None
    click.echo("", err=True)
    click.echo(
        f"recorded {res.samples} samples ({res.duration_s:.1f} s), {res.camera_frames} camera frames; source keypoints "
        + ", ".join(f"{k.tag_id}" for k in res.source)
    )
    click.echo(res.loop.line())
    if not yes and sys.stdin.isatty() and not click.confirm(f"keep {output}?", default=True):
        os.remove(output)
        click.echo("discarded")
        return
    click.echo(f"wrote {output}")


@click.command("run")
@_rig_options
@click.option(
    "--demo",
    "demo_paths",
    multiple=True,
    required=True,
    type=click.Path(exists=True, dir_okay=False),
    help="demonstration(s); the one needing the least re-targeting is used",
)
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="record the run (.mcap)")
@click.option("--speed", type=SPEED, help="speed factor (default: the task's)")
@click.option(
    "--scene",
    type=click.Choice(["random", "demo"]),
    default="random",
    show_default=True,
    help="with --sim: where the objects are",
)
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), help="write the transport's plot before running")
@click.option("--yes", is_flag=True, help="run without asking for confirmation")
@click.option("--force", is_flag=True, help="replace the recording OUTPUT if it exists")
@_live_option
@session_errors
def run_cmd(
    task_name,
    sim,
    runtime,
    board_port,
    robot_host,
    camera,
    calibration,
    seed,
    demo_paths,
    output,
    speed,
    scene,
    plot_path,
    yes,
    force,
    live,
) -> None:
    """Repeat a taught skill in the scene in front of the robot."""
    import sys

    from ..checks import InputError, check_output
    from ..demos import load_demo
    from ..run import RunRefused, run
    from .transport import PLOT_SUFFIXES

    if output:
        _check_recording(output, demo_paths, force=force, interactive=sys.stdin.isatty() and not yes)
    if plot_path:
        try:
            check_output(plot_path, "the plot", (*demo_paths, output), suffixes=PLOT_SUFFIXES)
        except InputError as e:
            raise click.ClickException(str(e)) from None

    demos = [load_demo(p) for p in demo_paths]
    for d in demos:
        if d.meta.get("damage"):
            click.echo(d.meta["damage"], err=True)  # a damaged recording: run on what is readable
    task, rig = _open_rig(task_name, sim, runtime, board_port, robot_host, camera, calibration, seed, scene)

    def confirm(res, rep) -> bool:
        if plot_path:
            from ..transport.plot import plot_transport

            plot_transport(demos[0], res, plot_path, joints=rep.joints)
            click.echo(f"plot: {plot_path}", err=True)
        click.echo(
            f"transported {len(res.t)} samples ({res.t[-1]:.1f} s), det J >= {res.det_min:.3f}; preflight passed", err=True
        )
        if yes or not sys.stdin.isatty():
            return True
        return click.confirm("execute?", default=False)

    with rig, _Live(rig, live):
        try:
            r = run(rig, demos, output, speed, confirm, status=lambda s: click.echo("\r" + s, nl=False, err=True))
        except RunRefused as e:
            raise click.ClickException(str(e)) from None
        except KeyboardInterrupt:
            click.echo(
                "\ninterrupted: the arm holds, the tendons are in HOLD" + (f"; {output} was finalised" if output else ""),
                err=True,
            )
            raise SystemExit(130) from None
    click.echo("", err=True)
    if r.aborted:
        raise click.ClickException(f"run not executed: {r.aborted}")
    click.echo("targets: " + ", ".join(f"{k.tag_id} at {k.position.round(3).tolist()}" for k in r.targets))
    click.echo(f"time to first motion command {r.t_first_motion_s:.2f} s (transport {r.t_transport_ms:.1f} ms)")
    if r.loop is not None:
        click.echo(r.loop.line())
    click.echo(
        f"tracking error p50 {r.tracking_mm['p50']:.1f} / p95 {r.tracking_mm['p95']:.1f} / max {r.tracking_mm['max']:.1f} mm"
    )
    click.echo("events: " + ("; ".join(r.events) if r.events else "none"))
    if output:
        click.echo(f"wrote {output}")


@click.command("demo")
@click.option(
    "--task",
    "task_name",
    default=None,
    help="task TOML or example name [default: stack_quick on the kinematic rig, stack (the platform's own) with --physics]",
)
@click.option("--runs", type=click.IntRange(1, 1000), default=5, show_default=True)
@click.option("--out", "out_dir", default="demo-out", show_default=True, type=click.Path(file_okay=False))
@click.option("--seed", type=int, default=1, show_default=True)
@click.option("--runtime", type=click.Choice(["cpython", "micropython"]), default="micropython", show_default=True)
@click.option(
    "--physics",
    is_flag=True,
    help="the MuJoCo rig: the soft arm, the objects and their contacts; a run is judged by where the objects end "
    "(the firmware's CPython runtime)",
)
@_live_option
@session_errors
def demo_cmd(task_name, runs, out_dir, seed, runtime, physics, live) -> None:
    """Teach a skill on the simulated rig, run it in new random scenes, print the results."""
    import os

    from ..demo import demo
    from ..task import load

    task = load(task_name or ("stack" if physics else "stack_quick"))
    try:
        os.makedirs(out_dir, exist_ok=True)
    except OSError as e:
        raise click.ClickException(f"cannot create the output folder {out_dir}: {e.strerror}") from None
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise click.ClickException(f"the output folder {out_dir} is not writable by this user")
    if physics and not (task.sim_objects or task.sim_placed):
        raise click.ClickException(
            f"task {task.name!r} has no [sim] objects for the physics rig: add them to its [sim] table "
            "(see tasks/stack.toml), or run without --physics"
        )
    source = click.get_current_context().get_parameter_source("runtime")
    if physics and runtime == "micropython" and source is not None and source.name != "DEFAULT":
        raise click.ClickException(
            "--physics runs the firmware's CPython runtime (the MicroPython runtime simulates its servos in its own "
            "process): leave out --runtime or give --runtime cpython"
        )
    ok, _rows = demo(
        task,
        out_dir,
        runs,
        seed,
        runtime,
        echo=click.echo,
        physics=physics,
        live=(lambda rig: _Live(rig, live)) if live else None,
    )
    if not ok:
        raise SystemExit(1)
