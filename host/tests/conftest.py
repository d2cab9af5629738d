import os
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SEED_DIR = os.path.join(os.path.dirname(ROOT), "shared", "data", "seed_experiments")
SEED_TASKS = ("dynamic_grasp", "push_red", "walls_red", "stack_two")


@pytest.fixture
def seed_dir():
    if not os.path.isdir(SEED_DIR):
        pytest.skip("the platform's seed recordings are not here (expected ../shared/data/seed_experiments beside the clone)")
    return SEED_DIR


def wait_or_kill(proc: subprocess.Popen, timeout: float = 120.0) -> int:
    """Wait for a child to exit (a hang guard, not a timing requirement); one that hangs is
    killed, so that it does not go on loading the machine for the rest of the suite, and
    the test fails saying so."""
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(f"{' '.join(map(str, proc.args[:5]))} did not exit within {timeout:.0f} s (killed)")
