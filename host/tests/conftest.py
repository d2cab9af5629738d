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


@pytest.fixture(autouse=True)
def _sdk_waits_for_a_busy_simulator(monkeypatch):
    """ROBOTIS's dynamixel-sdk waits LATENCY_TIMER x 2 + 2 ms (34 ms) for a status packet
    (port_handler.setPacketTimeout), the adapter's latency its docs tell users to set. The
    servo simulator here answers from a thread of a busy test machine, which can be kept
    off the CPU longer than that (a COMM_RX_TIMEOUT in a fresh-clone run beside a demo and
    two busy processes): the tests give it 250 ms, as a slow adapter would need."""
    try:
        from dynamixel_sdk import port_handler
    except ImportError:
        return
    monkeypatch.setattr(port_handler, "LATENCY_TIMER", 250)
