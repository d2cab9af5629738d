"""The board and its servos: `emulate`, `sim servos`, `flash`, `servo scan|setup|info`."""

from __future__ import annotations

import click

from .errors import servo_errors


@click.group("sim")
def sim_group() -> None:
    """Simulated devices for trying things without hardware."""


@sim_group.command("servos")
@click.option("--ids", default="1,2", show_default=True, help="servo ids, comma-separated")
@click.option("--model", "model_key", type=click.Choice(["mx28", "mx64", "mx106", "xm430"]), default="mx28", show_default=True)
@click.option("--link", required=True, type=click.Path(dir_okay=False), help="make this path a symlink to the pseudo-terminal")
def sim_servos(ids: str, model_key: str, link: str) -> None:
    """Serve simulated Dynamixel servos on a pseudo-terminal until interrupted.

    Any Protocol 2.0 client (dynamixel-sdk, the Dynamixel Wizard through socat, the
    firmware's driver) opens LINK like a U2D2 port."""
    import time

    from ..emulator import EmulatorError, make_servos, parse_ids, servo_server
    from ..servo_tools import MODEL_NAMES, model_name

    try:
        id_list = parse_ids(ids)
    except EmulatorError as e:
        raise click.BadParameter(str(e), param_hint="--ids") from None
    number = MODEL_NAMES[model_key]
    try:
        srv = servo_server(make_servos(id_list, number), link).start()
    except FileExistsError as e:
        raise click.ClickException(str(e)) from None
    click.echo(f"{len(id_list)} simulated {model_name(number)} (ids {ids}) on {srv.path}, linked at {link}")
    click.echo("Ctrl-C to stop")
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        srv.stop()


@click.command("emulate")
@click.option(
    "--link", required=True, type=click.Path(dir_okay=False), help="make this path a symlink to the board's pseudo-terminal"
)
@click.option("--runtime", type=click.Choice(["cpython", "micropython"]), default="cpython", show_default=True)
@click.option("--ids", default="1,2", show_default=True, help="simulated servo ids")
@click.option("--model", "model_key", type=click.Choice(["mx28", "mx64", "mx106", "xm430"]), default="mx28", show_default=True)
@click.option("--storage", type=click.Path(file_okay=False), help="folder for the board's flash (parameters); default in memory")
def emulate(link: str, runtime: str, ids: str, model_key: str, storage: str | None) -> None:
    """Run the board firmware on simulated hardware behind a pseudo-terminal.

    Open LINK with `hybridctl` (or any serial tool) like a board. Test-only commands go
    to the control socket LINK.ctl, one line each: press N, release N,
    inject overload|overheat|silent|corrupt|late|clear ID [VALUE], stall MS, reset."""
    import time

    from ..emulator import Emulator, EmulatorError, parse_ids, stop_on_sigterm
    from ..servo_tools import MODEL_NAMES

    try:
        emu = Emulator(link, runtime, parse_ids(ids), MODEL_NAMES[model_key], storage).start()
    except (EmulatorError, OSError) as e:
        raise click.ClickException(str(e)) from None
    click.echo(f"emulated board ({runtime}) on {emu.path}, linked at {link}; control socket {emu.control_path}")
    click.echo("Ctrl-C to stop")
    stop_on_sigterm()  # a SIGTERM ends it like Ctrl-C: the link and control files are removed
    try:
        while emu.error is None:
            time.sleep(0.2)
        raise click.ClickException(f"the emulated firmware stopped: {emu.error}")
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()


@click.command("flash")
@click.option("--port", default="auto", show_default=True, help="the board's USB serial port (mpremote's auto finds one)")
@click.option("--dry-run", is_flag=True, help="print the steps only")
@click.option("--verify-only", is_flag=True, help="skip copying; only check the running firmware with HELLO")
def flash_cmd(port: str, dry_run: bool, verify_only: bool) -> None:
    """Copy the firmware and protocol codec to the board, reset it, and verify with HELLO."""
    from ..board import SchemaMismatch
    from ..flash import FlashError, flash, verify

    try:
        if not verify_only:
            click.echo(f"flashing the board on {port}:")
            flash(port, dry_run, click.echo)
        if dry_run:
            click.echo("  then: HELLO, checking firmware version, protocol version and schema hash")
            return
        h = verify(port, flashed=not verify_only)
    except (FlashError, SchemaMismatch) as e:
        raise click.ClickException(str(e)) from None
    from protocol import codec as C

    click.echo(
        f"board {h.board_id}: firmware {h.fw_version}, protocol {h.version}, schema {h.schema_hash:#010x} (host {C.schema_hash():#010x}): ok"
    )
    click.echo(f"servos {h.servo_ids} models {h.servo_models}, loop {h.loop_hz} Hz, STATE {h.state_hz} Hz")


@click.group("servo")
def servo_group() -> None:
    """Servo set-up through a USB adapter (U2D2), with ROBOTIS's dynamixel-sdk."""


def _latency_advice(port: str) -> None:
    """The FTDI latency-timer advice for this port, if it needs any (on stderr)."""
    from ..servo_tools import latency_advice

    advice = latency_advice(port)
    if advice:
        click.echo(advice, err=True)


@servo_group.command("scan")
@click.option("--port", required=True, help="the adapter's serial port, e.g. /dev/ttyUSB0")
@click.option("--baud", "bauds", multiple=True, type=int, help="baud rates to try (default: all common ones)")
@servo_errors
def servo_scan(port: str, bauds: tuple[int, ...]) -> None:
    """Find servos: id, model, firmware and baud rate."""
    from ..servo_tools import scan

    found = scan(port, list(bauds) or None, progress=lambda b: click.echo(f"  trying {b} baud ...", err=True))
    if not found:
        raise click.ClickException(
            f"no servo answered on {port}: check the servos' power (12 V), the cable, and the adapter's mode (TTL for MX/X)"
        )
    for f in found:
        click.echo(f"id {f.id:3d}  {f.model_name:12s} (model {f.model}, firmware {f.firmware})  at {f.baud} baud")
    _latency_advice(port)


@servo_group.command("setup")
@click.option("--port", required=True)
@click.option("--baud", type=int, default=57600, show_default=True, help="the servo's current baud rate")
@click.option("--id", "dxl_id", type=int, required=True, help="the servo's current id")
@click.option("--new-id", type=int)
@click.option("--new-baud", type=int, help="e.g. 1000000 (the board's default)")
@click.option("--mode", type=int, help="operating mode: 16 PWM (the board's default), 0 current, 5 current-based position")
@click.option("--pwm-limit", type=int)
@click.option("--current-limit", type=int)
@click.option("--shutdown", type=int, help="Shutdown mask (default on the servo: 52)")
@click.option("--force", is_flag=True, help="switch torque off first if it is on")
@servo_errors
def servo_setup(port, baud, dxl_id, new_id, new_baud, mode, pwm_limit, current_limit, shutdown, force) -> None:
    """Write the settings the tendon board expects (return delay 0, mode, limits, id, baud)."""
    from ..servo_tools import setup

    for line in setup(port, baud, dxl_id, new_id, new_baud, mode, pwm_limit, current_limit, shutdown, force):
        click.echo(f"  {line}")
    _latency_advice(port)


@servo_group.command("info")
@click.argument("dxl_id", type=int)
@click.option("--port", required=True)
@click.option("--baud", type=int, default=57600, show_default=True)
@servo_errors
def servo_info(dxl_id: int, port: str, baud: int) -> None:
    """Dump one servo's control table."""
    from ..servo_tools import describe, info

    for name, addr, size, access, value in info(port, baud, dxl_id):
        extra = describe(name, value)
        click.echo(f"{addr:4d}  {name:24s} {size}  {access:10s} {value}" + (f"  {extra}" if extra else ""))
