"""The paper's views of a transport: 3-D paths and the top view, with keypoints."""

from __future__ import annotations

import numpy as np

from .core import Demo, Result
from .preflight import JointPath


def plot_transport(demo: Demo, res: Result, path: str, title: str | None = None, joints: JointPath | None = None) -> None:
    """The 3-D paths and the top view; with `joints` (preflight's Report.joints), a third
    panel of each joint's margin to its nearer limit along the plan."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 3 if joints is not None else 2
    fig = plt.figure(figsize=(6 * cols, 5.5))
    ax = fig.add_subplot(1, cols, 1, projection="3d")
    src = np.array([k.position for k, _ in res.pairs])
    tgt = np.array([k.position for _, k in res.pairs])
    ax.plot(*demo.pos.T, color="0.5", lw=1.2, label="demonstration")
    ax.plot(*res.pos.T, color="C0", lw=1.6, label="transported")
    ax.scatter(*src.T, color="C3", marker="s", s=40, label="source keypoints")
    ax.scatter(*tgt.T, color="C2", marker="^", s=50, label="target keypoints")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize=8)
    ax2 = fig.add_subplot(1, cols, 2)
    ax2.plot(demo.pos[:, 0], demo.pos[:, 1], color="0.5", lw=1.2)
    sc = ax2.scatter(res.pos[:, 0], res.pos[:, 1], c=res.sigma * 1000, s=4, cmap="viridis")
    ax2.scatter(src[:, 0], src[:, 1], color="C3", marker="s", s=40)
    ax2.scatter(tgt[:, 0], tgt[:, 1], color="C2", marker="^", s=50)
    for (ks, _kt), s, t in zip(res.pairs, src, tgt):
        ax2.annotate("", t[:2], s[:2], arrowprops={"arrowstyle": "->", "color": "C2", "lw": 0.8})
        ax2.annotate(str(ks.tag_id), s[:2], fontsize=8, xytext=(4, 4), textcoords="offset points")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_xlabel("x [m]")
    ax2.set_ylabel("y [m]")
    ax2.set_title("top view (colour: GP std, mm)")
    fig.colorbar(sc, ax=ax2, shrink=0.8)
    if joints is not None:
        ax3 = fig.add_subplot(1, cols, 3)
        margin = np.degrees(np.minimum(joints.q - joints.arm.q_min[None], joints.arm.q_max[None] - joints.q))
        for j in range(margin.shape[1]):
            ax3.plot(joints.t, margin[:, j], lw=1.1, label=joints.arm.joint_names[j])
        ax3.axhline(0.0, color="C3", lw=0.8)
        ax3.set_xlabel("t [s]")
        ax3.set_ylabel("margin to the nearer joint limit [deg]")
        ax3.set_title(f"joint margins ({joints.arm.name})")
        ax3.legend(fontsize=7, ncol=2)
    fig.suptitle(title or f"{demo.name}: {res.linear.mode} + GP, l = {res.gp.hyper.length_scale.round(3).tolist()} m")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
