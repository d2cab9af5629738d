"""`hybridctl plot`: the paper's views of a recording: 3-D path, top view with keypoints, tendons."""

from __future__ import annotations

from .recording import read_recording


def plot_recording(path: str, out: str) -> str | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = read_recording(path)
    pose = rec.topic("/tool/pose")
    t0 = pose.t_ns[0]
    fig = plt.figure(figsize=(14, 4.8))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot(*pose.values[:, :3].T, color="C0")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title("tool path")
    ax2 = fig.add_subplot(1, 3, 2)
    ax2.plot(pose.values[:, 0], pose.values[:, 1], color="C0", lw=1)
    for topic in rec.keypoint_topics():
        kp = rec.series[topic].values[:, :3]
        ax2.scatter(kp[:, 0], kp[:, 1], s=6, label=topic.rsplit("_", 1)[1])
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_title("top view, tag detections")
    ax2.legend(fontsize=7)
    ax3 = fig.add_subplot(1, 3, 3)
    for topic, style in (("/tendon/reference", "--"), ("/tendon/state", "-")):
        if topic in rec.series:
            s = rec.series[topic]
            t = (s.t_ns - t0) * 1e-9
            for k in range(2):
                ax3.plot(t, s.values[:, k] * 1000, style, label=f"{topic.split('/')[-1]} {k + 1}", color=f"C{k + 1}")
    ax3.set_xlabel("t [s]")
    ax3.set_ylabel("tendon length [mm]")
    ax3.legend(fontsize=7)
    ax3.set_title("tendons")
    fig.suptitle(path.rsplit("/", 1)[-1] + ("" if rec.complete else "  (cut short: read up to the last flush)"))
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return rec.note()
