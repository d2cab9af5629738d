"""Library errors become click errors: the message, no traceback, exit 1."""

from __future__ import annotations

import functools

import click


def errors_as_click(exception_types):
    """A decorator: the library errors that `exception_types()` returns (imported when the
    command runs, so that `--help` stays fast) become click errors."""

    def deco(fn):
        @functools.wraps(fn)
        def wrapper(*a, **k):
            try:
                return fn(*a, **k)
            except exception_types() as e:
                raise click.ClickException(str(e)) from None

        return wrapper

    return deco


def _session_types():
    from ..board import BoardError
    from ..emulator import EmulatorError
    from ..link import LinkError
    from ..perception.tags import PerceptionError
    from ..recording import RecordingError
    from ..robot.base import RobotError
    from ..session import SessionError
    from ..task import TaskError
    from ..transport.core import TransportError

    return (
        BoardError,
        LinkError,
        RobotError,
        PerceptionError,
        SessionError,
        TransportError,
        RecordingError,
        EmulatorError,
        TaskError,
    )


def _perception_types():
    from ..perception.tags import PerceptionError
    from ..robot.base import RobotError

    return (PerceptionError, RobotError)


def _servo_types():
    from ..servo_tools import ServoToolError

    return (ServoToolError, ValueError)


session_errors = errors_as_click(_session_types)
perception_errors = errors_as_click(_perception_types)
servo_errors = errors_as_click(_servo_types)
