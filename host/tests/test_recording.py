"""Recordings: ROS 2 types in MCAP, readable after Ctrl-C and after SIGKILL."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from conftest import wait_or_kill
from hybridctl.demos import read_demo
from hybridctl.recording import Recorder, read_recording


def _write(path, n=200, rate=50.0):
    with Recorder(
        str(path), {"hybridctl": {"task": "unit"}, "source_keypoints": {"json": '[{"tag_id": 3, "position_m": [0.5, 0, 0]}]'}}
    ) as r:
        for i in range(n):
            t = int(1e9 + i * 1e9 / rate)
            r.pose(t, [0.4 + i * 1e-3, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0])
            r.reference(t, [i * 1e-5, -i * 1e-5])
            r.tendons(t, [i * 1e-5, -i * 1e-5], [0.0, 0.0], [10.0, -10.0])
            r.buttons(t, i % 16)
            if i % 10 == 0:
                r.keypoint(t, 3, [0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
        r.event(t, code="BOOT")


def test_roundtrip_with_ros2_types(tmp_path):
    p = tmp_path / "rec.mcap"
    _write(p)
    rec = read_recording(str(p))
    assert rec.complete
    assert rec.metadata["hybridctl"]["task"] == "unit"
    assert len(rec.topic("/tool/pose").t_ns) == 200
    assert rec.topic("/buttons").values.shape == (200, 4)
    assert rec.effort["/tendon/state"][5].tolist() == [10.0, -10.0]
    assert rec.keypoint_topics() == ["/keypoints/tag_3"]
    assert rec.events[0][1] == {"code": "BOOT"}
    demo = read_demo(str(p))
    assert len(demo.t) == 200 and abs(demo.t[-1] - 199 / 50) < 1e-9
    assert demo.source[0].tag_id == 3
    np.testing.assert_allclose(demo.tendon[10], [1e-4, -1e-4])


def test_mcap_tooling_reads_it(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    p = tmp_path / "rec.mcap"
    _write(p)
    with open(p, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert {"/tool/pose", "/tendon/state", "/tendon/reference", "/buttons", "/events"} <= topics
        schema_names = {s.name for s in summary.schemas.values()}
        assert "geometry_msgs/msg/PoseStamped" in schema_names
        n = sum(1 for _ in reader.iter_decoded_messages(topics=["/tool/pose"]))
    assert n == 200


WRITER = textwrap.dedent(
    """
    import sys, time
    from hybridctl.recording import Recorder
    r = Recorder(sys.argv[1])
    i = 0
    try:
        while True:
            t = time.time_ns()
            r.pose(t, [0.4, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0])
            r.reference(t, [0.0, 0.0])
            i += 1
            if i == 25:
                print("started", flush=True)
            time.sleep(0.02)
    finally:
        r.close()
    """
)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_interrupted_recording_still_reads(tmp_path, sig):
    p = tmp_path / "rec.mcap"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(p)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "started"
    time.sleep(2.5)
    killed_at = time.time_ns()
    proc.send_signal(sig)
    wait_or_kill(proc)
    rec = read_recording(str(p))
    t = rec.topic("/tool/pose").t_ns
    assert rec.complete == (sig == signal.SIGINT)
    lost_s = (killed_at - t[-1]) * 1e-9
    assert lost_s <= 1.0, f"lost {lost_s:.2f} s"
    assert len(t) > 100
    assert os.path.getsize(p) > 0
