"""The live view (issue 17) with a real client: a WebSocket client (the websockets package)
speaking the Foxglove WebSocket protocol subscribes to a live `demo` and decodes what
arrives."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

pytest.importorskip("foxglove")
pytest.importorskip("websockets")

from mcap_ros2._dynamic import generate_dynamic  # noqa: E402

from hybridctl.demo import demo  # noqa: E402
from hybridctl.live import FIXED_TOPICS, LiveError, LiveView, Subscriber, draw_outline, parse_address  # noqa: E402
from hybridctl.recording import MSGDEFS, LiveOnly  # noqa: E402
from hybridctl.task import load  # noqa: E402

# foxglove-sdk 0.30 speaks the Foxglove WebSocket protocol under the subprotocol
# foxglove.sdk.v1 (earlier SDKs and servers: foxglove.websocket.v1); offered both, it picks
pytestmark = pytest.mark.filterwarnings("ignore:connect\\(\\) must be used:DeprecationWarning")

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def test_addresses_are_checked():
    assert parse_address("127.0.0.1:8765") == ("127.0.0.1", 8765)
    assert parse_address(":0") == ("127.0.0.1", 0)
    with pytest.raises(LiveError, match="HOST:PORT"):
        parse_address("localhost:http")
    with pytest.raises(LiveError, match="0-65535"):
        parse_address("127.0.0.1:70000")


def test_a_taken_port_is_refused_with_the_fix():
    a = LiveView("127.0.0.1:0")
    try:
        with pytest.raises(LiveError, match="another port"):
            LiveView(f"127.0.0.1:{a.port}")
    finally:
        a.close()


def test_outlines_are_drawn_into_the_image():
    img = np.zeros((40, 40), dtype=np.uint8)
    draw_outline(img, np.array([[10, 10], [30, 10], [30, 30], [10, 30]], dtype=float))
    assert img[10, 20] == 255 and img[20, 30] == 255 and img[20, 20] == 0


def test_a_live_physics_demo_is_seen_by_a_client_and_a_stalled_one_changes_nothing(tmp_path):
    """A demo on the physics rig (teach and one run of the dynamic grasp, the shortest skill)
    served live: a client subscribed to every channel gets the recording's topics at their rates,
    decodable as the advertised ROS 2 types, the 3-D scene with the soft arm and the object,
    and the camera image; a second client that subscribes and never reads again does not
    stop the demo. And the run's row carries the physics' judgement (issue 15, item 6): its
    outcome and reason, a success only if the judge says so."""
    views: list[LiveView] = []
    clients: list[Subscriber] = []

    class Open:
        def __init__(self, rig) -> None:
            self.rig = rig

        def __enter__(self):
            v = LiveView("127.0.0.1:0")
            v.tag_sizes = dict(self.rig.task.sizes)
            v.world = self.rig.live_scene()
            self.rig.live = v
            views.append(v)
            clients.append(Subscriber(v.url))
            clients.append(Subscriber(v.url, slow=True))
            return v

        def __exit__(self, *exc) -> None:
            self.rig.live = None

    try:
        ok, rows = demo(
            load("dynamic_grasp"), str(tmp_path), runs=1, seed=3, echo=lambda *_: None, plots=False, physics=True, live=Open
        )
    finally:
        for c in clients:
            c.close()
        for v in views:
            v.close()
    assert len(rows) == 1 and rows[0].index == 1 and not rows[0].note, rows  # the run went through
    row = rows[0]
    assert row.outcome.startswith(("success", "failure")) and "object" in row.outcome, row.outcome
    assert ok == row.ok and (row.ok is False or row.outcome.startswith("success"))
    assert json.loads((tmp_path / "dynamic_grasp-results.json").read_text())[0]["outcome"] == row.outcome
    # the run's recording carries the simulated world's ground truth, marked as such, to its
    # end, and the judge's outcome: what happened can be checked from the recording alone
    from hybridctl.recording import read_recording

    rec = read_recording(str(tmp_path / "dynamic_grasp-run1.mcap"))
    truth = [t for t in rec.series if t.startswith("/sim/objects/")]
    assert truth, sorted(rec.series)
    end = rec.topic("/tool/pose").t_ns[-1]
    for t in truth:
        st = rec.topic(t).t_ns
        assert st[-1] >= end - 300_000_000 and len(st) > 20, (t, len(st))  # at the camera's rate, to the end
    assert "ground_truth" in rec.metadata, sorted(rec.metadata)
    outcomes = [e for _t, e in rec.events if e.get("event") == "outcome" and e.get("source") == "sim"]
    assert len(outcomes) == 1 and outcomes[0]["ok"] == row.ok and outcomes[0]["reason"] in row.outcome, outcomes
    # and so does the demonstration's: what the teach did to the objects, from its recording alone
    taught = read_recording(str(tmp_path / "dynamic_grasp-demo.mcap"))
    outcomes = [e for _t, e in taught.events if e.get("event") == "outcome" and e.get("source") == "sim"]
    assert len(outcomes) == 1 and outcomes[0]["ok"] and "held" in outcomes[0]["reason"], outcomes
    assert any(t.startswith("/sim/objects/") for t in taught.series), sorted(taught.series)

    fast = clients[0]
    assert fast.info.get("name") == "hybridctl"
    topics = {ch["topic"]: ch for ch in fast.channels.values()}
    for t in ("/tool/pose", "/tendon/state", "/tendon/reference", "/buttons", "/events", "/scene", "/camera/image"):
        assert t in topics, sorted(topics)
    assert any(t.startswith("/keypoints/tag_") for t in topics)
    # the same ROS 2 types and definitions as the recording, and every payload decodes
    for topic, ch in topics.items():
        if ch["schemaName"] in MSGDEFS:
            assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg" and ch["schema"] == MSGDEFS[ch["schemaName"]]
            dec = generate_dynamic(ch["schemaName"], ch["schema"])[ch["schemaName"]]
            for _t, _ns, payload in fast.got.get(topic, []):
                dec(payload)
    assert "/tool/pose" in fast.got, ({t: len(v) for t, v in fast.got.items()}, fast.ended, fast.status)
    poses = fast.got["/tool/pose"]
    msg = generate_dynamic("geometry_msgs/msg/PoseStamped", MSGDEFS["geometry_msgs/msg/PoseStamped"])[
        "geometry_msgs/msg/PoseStamped"
    ](poses[-1][2])
    assert msg.header.frame_id == "panda_link0" and 0.0 < msg.pose.position.z < 1.0
    # the rates: 50 Hz poses (their own stamps), the scene at up to 10 Hz, images at up to 2 Hz
    stamps = np.array([ns for _t, ns, _p in poses]) / 1e9
    assert len(stamps) > 500  # teach (7 s) and the run (5 s at speed 1.5) at 50 Hz
    assert 0.018 <= float(np.median(np.diff(stamps))) <= 0.022
    scenes = fast.got["/scene"]
    arrivals = [t for t, _ns, _p in scenes]
    assert len(arrivals) >= 10 and len(arrivals) / (arrivals[-1] - arrivals[0]) <= 11
    assert topics["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    last = scenes[-1][2]
    for entity in (b"table", b"tool_path", b"plan", b"soft_arm", b"object", b"tag_14"):
        assert entity in last, entity  # the entities' ids, as the protobuf carries them
    imgs = [t for t, _ns, _p in fast.got["/camera/image"]]
    assert len(imgs) >= 2 and len(imgs) / max(imgs[-1] - imgs[0], 1e-3) <= 2.5
    # nothing was lost between the rig and a client that reads
    assert views[0].dropped == 0, views[0].dropped


def _wait_for(pred, seconds: float = 30.0) -> bool:
    """pred() true within `seconds` (what a client gets takes as long as a busy machine makes it)."""
    deadline = time.monotonic() + seconds
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def test_a_client_finds_the_rigs_topics_before_anything_is_published():
    """The topics every rig publishes are advertised in the first advertisement a client
    gets, before the rig sends anything, and what is then published on them reaches it: a
    channel made only when its first message came, while a client was connecting, was once
    refused to that client's subscription on a busy machine, and the client never got that
    topic."""
    v = LiveView("127.0.0.1:0")
    client = Subscriber(v.url)
    try:
        _wait_for(lambda: len(client.subs) >= len(FIXED_TOPICS) + 2)
        topics = {ch["topic"] for ch in client.channels.values()}
        assert set(FIXED_TOPICS) | {"/scene", "/camera/image"} <= topics, sorted(topics)

        def got_one() -> bool:  # published until it arrives: when the subscription lands is the server's
            LiveOnly(v).event(time.time_ns(), kind="hello")
            return "/events" in client.got

        _wait_for(got_one)
    finally:
        client.close()
        v.close()
    assert client.got.get("/events"), (client.got.keys(), client.status)
    assert not client.status, client.status


def test_the_layout_shows_the_topics_the_live_view_serves():
    """tools/hybridctl.foxglove-layout.json opens the 3-D scene, the camera, the tendons,
    the buttons and the events: every topic it names is one the live view serves."""
    import os
    import re

    from hybridctl.live import LIVE_TOPICS

    path = os.path.join(os.path.dirname(__file__), "..", "..", "tools", "hybridctl.foxglove-layout.json")
    layout = json.load(open(path))
    panels = set(layout["configById"])
    assert {"3D!hybridctl", "Image!camera", "Plot!tendons", "Plot!buttons", "RawMessages!events"} <= panels

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert set(leaves(layout["layout"])) == panels  # every panel is placed, none twice
    named = set(re.findall(r'"(/[a-z_/0-9]+)', json.dumps(layout["configById"])))
    served = set(LIVE_TOPICS)
    assert named and {t.split(".")[0] for t in named} <= served, named - served


def test_an_evaluation_trial_is_seen_live_and_is_the_same_trial_unseen():
    """`hybridctl eval --live`: a trial in lockstep shown to a client (the arm and the objects
    in the scene, the targets, the plan, the tool, the trial's record on /events), and its
    record is the one the trial gives unwatched (the view only reads)."""
    from hybridctl import eval as ev

    trial = ev.trials_for("dynamic_grasp", 1, seed=6)[0]  # the shortest skill
    v = LiveView("127.0.0.1:0")
    client = Subscriber(v.url)
    try:
        seen = ev.run_trial(trial, "replay", live=v)
        # the record, published last, reaches the client (as long as the machine takes)
        _wait_for(lambda: any(b'"kind": "trial"' in p for *_, p in client.got.get("/events", [])))
    finally:
        client.close()
        v.close()
    topics = {ch["topic"] for ch in client.channels.values()}
    for t in ("/tool/pose", "/tendon/state", "/tendon/reference", "/events", "/scene", "/keypoints/tag_14"):
        assert t in topics, sorted(topics)
    last = client.got["/scene"][-1][2]
    for entity in (b"soft_arm", b"object", b"tool_path", b"plan"):
        assert entity in last, entity
    assert "/events" in client.got, ({t: len(v) for t, v in client.got.items()}, client.ended, client.status)
    events = [
        generate_dynamic("std_msgs/msg/String", MSGDEFS["std_msgs/msg/String"])["std_msgs/msg/String"](p).data
        for *_, p in client.got["/events"]
    ]
    trial_events = [json.loads(e) for e in events if '"kind": "trial"' in e]
    assert trial_events and trial_events[-1]["reason"] == seen["reason"] and trial_events[-1]["variant"] == "replay"
    assert ev.run_trial(trial, "replay") == seen
