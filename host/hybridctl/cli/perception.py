"""What the camera sees: `detect`, `calibrate`, `camera record`."""

from __future__ import annotations

import click

from .errors import perception_errors
from .params import Finite

_CAMERA_HELP = "realsense, playback FILE or synthetic SCENE.json (also written playback:FILE)"
_ROBOT_HELP = "the arm: a Panda's ADDRESS, fr3:ADDRESS for an FR3, or sim"


@click.command("detect")
@click.option("--camera", help=_CAMERA_HELP + "; default realsense")
@click.argument("camera_file", required=False, type=click.Path(dir_okay=False))
@click.option(
    "--image", "images", multiple=True, type=click.Path(dir_okay=False), help="an image file (repeat: frames of one scene)"
)
@click.option("--intrinsics", type=click.Path(dir_okay=False), help="K.json for --image: fx, fy, cx, cy [, coeffs]")
@click.option("--task", "task_name", help="task TOML (or example name): tag ids, sizes, names")
@click.option("--tag-size", type=Finite(0.003, 0.9, "m"), help="the tags' black-square edge in metres, without a task")
@click.option("--frames", type=click.IntRange(1, 1000), help="frames to average [5; with --image, one per image]")
@click.option("--calibration", type=click.Path(dir_okay=False), help="ee_T_cam from `hybridctl calibrate` [hand_eye.json]")
@click.option("--robot", "robot_spec", help="read the arm pose from " + _ROBOT_HELP)
@click.option("--arm-pose", type=click.Path(dir_okay=False), help="base_T_ee as JSON (position_m, orientation_xyzw)")
@click.option(
    "--family",
    type=click.Choice(
        ["tag36h11", "tag25h9", "tag16h5", "tagCircle21h7", "tagCircle49h12", "tagStandard41h12", "tagStandard52h13"]
    ),
    default="tag36h11",
    show_default=True,
)
@click.option("--json", "as_json", is_flag=True, help="print the keypoints as JSON (the transport's keypoint format)")
@perception_errors
def detect_cmd(
    camera, camera_file, images, intrinsics, task_name, tag_size, frames, calibration, robot_spec, arm_pose, family, as_json
) -> None:
    """Print the AprilTag keypoints in the robot frame (the camera frame without an arm pose)."""
    import json
    from contextlib import ExitStack

    from ..devices import open_camera, open_robot
    from ..perception.commands import arm_pose_from_file, arm_pose_from_robot, config_from, detect, format_table
    from ..transport.io import keypoints_to_json

    cfg = config_from(task_name, tag_size, family)
    with ExitStack() as stack:
        pose_now = None
        if arm_pose:
            pose_now = arm_pose_from_file(arm_pose)
        elif robot_spec:
            robot = open_robot(robot_spec)
            robot.connect()
            stack.callback(robot.disconnect)
            pose_now = arm_pose_from_robot(robot)
        cam = stack.enter_context(open_camera(camera, camera_file, list(images), intrinsics))
        n = frames if frames is not None else (len(images) if images else 5)
        kps, frame = detect(cam, cfg, n, calibration, pose_now)
    if as_json:
        click.echo(json.dumps(keypoints_to_json(kps), indent=1))
    else:
        click.echo(format_table(kps, frame))


@click.command("calibrate")
@click.option("--sim", is_flag=True, help="the simulated Panda and synthetic camera")
@click.option("--robot", "robot_spec", help=_ROBOT_HELP + " (hardware)")
@click.option("--camera", default="realsense", show_default=True, help=_CAMERA_HELP)
@click.option("--poses", type=click.IntRange(3, 200), default=15, show_default=True)
@click.option("--frames", type=click.IntRange(1, 100), default=5, show_default=True, help="frames per pose")
@click.option(
    "--tag-id", type=click.IntRange(0, 586), default=0, show_default=True, help="the calibration tag on the table (tag36h11)"
)
@click.option("--tag-size", type=Finite(0.003, 0.9, "m"), default=0.08, show_default=True, help="its black-square edge (m)")
@click.option("-o", "--output", default="hand_eye.json", show_default=True, type=click.Path(dir_okay=False))
@click.option("--check", "check_path", type=click.Path(dir_okay=False), help="re-measure with this calibration instead")
@click.option("--seed", type=int, default=0, show_default=True, help="with --sim: the poses and image noise")
@click.option("--resume", is_flag=True, help="continue an interrupted calibration from OUTPUT.poses.jsonl")
@perception_errors
def calibrate_cmd(sim, robot_spec, camera, poses, frames, tag_id, tag_size, output, check_path, seed, resume) -> None:
    """Eye-in-hand calibration: ee_T_cam from N arm poses looking at a tag on the table.

    Each pose is written to OUTPUT.poses.jsonl as it is taken: an interrupted calibration
    continues with --resume."""
    import os

    from ..checks import InputError, check_output
    from ..devices import open_camera, open_robot, simulated_calibration
    from ..perception.calibration import Journal, check, load_calibration, save_calibration, solve
    from ..perception.commands import calibrate_by_hand, error_against, report_check, report_solution

    journal = Journal(output + ".poses.jsonl")
    try:
        if not check_path:
            check_output(output, "the calibration", suffixes=[".json"])
            check_output(journal.path, "the calibration's journal")
    except InputError as e:
        raise click.ClickException(str(e)) from None
    if os.path.exists(journal.path) and not resume and not sim and not check_path:
        raise click.ClickException(
            f"{journal.path} holds the poses of an earlier calibration: continue it with --resume, or remove the file"
        )
    truth = None
    if sim:
        click.echo(f"simulated Panda, synthetic camera: tag {tag_id} ({tag_size * 1000:.0f} mm) on the table, {poses} poses")
        views, truth, cam = simulated_calibration(poses, frames, tag_id, tag_size, seed, log=click.echo)
    else:
        if not robot_spec:
            raise click.ClickException("hardware calibration needs --robot ADDRESS (or --sim for the simulated rig)")
        robot = open_robot(robot_spec)
        with open_camera(camera) as cam:
            robot.connect()
            try:
                prompt = lambda m: click.prompt(m, default="", show_default=False)  # noqa: E731
                views = calibrate_by_hand(
                    robot, cam, poses, frames, tag_id, tag_size, prompt, click.echo, None if check_path else journal
                )
            finally:
                robot.disconnect()
    if check_path:
        X = load_calibration(check_path)
        r = check(views, X)
        click.echo(report_check(check_path, r, X, truth))
        if not r["ok"]:
            raise click.ClickException(
                f"the calibration is off by more than {r['limit_mm']:.0f} mm ({r['tag_spread_mm']:.1f} mm): calibrate again"
            )
        return
    X, info = solve(views, cam.intr)
    if truth is not None:
        info.update(error_against(X, truth))
    click.echo(report_solution(X, info, truth))
    save_calibration(output, X, info, cam.serial)
    if os.path.exists(journal.path):
        os.remove(journal.path)  # the calibration is saved: the journal has served
    click.echo(f"saved {output}")


@click.group("camera")
def camera_group() -> None:
    """Camera tools: record a RealSense recording (.db3) to replay later."""


@camera_group.command("record")
@click.argument("output", type=click.Path(dir_okay=False))
@click.option("--camera", default="realsense", show_default=True, help="realsense or synthetic SCENE.json")
@click.argument("camera_file", required=False, type=click.Path(dir_okay=False))
@click.option("--frames", type=click.IntRange(1, 100000), default=30, show_default=True)
@perception_errors
def camera_record(output, camera, camera_file, frames) -> None:
    """Record frames with their intrinsics and serial to OUTPUT (.db3, plays back with --camera playback)."""
    from ..devices import open_camera
    from ..perception.camera import record

    if not output.endswith((".db3", ".bag")):
        raise click.ClickException(f"{output}: RealSense recordings end in .db3")
    cam = open_camera(camera, camera_file)
    try:
        n = record(output, cam, frames)
    finally:
        cam.close()
    click.echo(f"recorded {n} frames ({cam.intr.width}x{cam.intr.height}, serial {cam.serial}) to {output}")
