"""Gaussian-process transportation of a demonstration (the learning core).

from hybridctl.demos import load_demo            # .mcap, .csv or a seed .npz
from hybridctl.transport import load_keypoints, transport, preflight
demo = load_demo("demo.mcap")
res = transport(demo, load_keypoints("targets.json"))
report = preflight.check(res)
"""

from . import preflight
from .core import (
    Demo,
    Keypoint,
    LinearMap,
    Options,
    Result,
    TransportError,
    choose_demo,
    fit_linear,
    match_keypoints,
    retarget,
    transport,
)
from .io import load_demo, load_keypoints, write_csv

__all__ = [
    "Demo",
    "Keypoint",
    "LinearMap",
    "Options",
    "Result",
    "TransportError",
    "choose_demo",
    "fit_linear",
    "load_demo",
    "load_keypoints",
    "match_keypoints",
    "preflight",
    "retarget",
    "transport",
    "write_csv",
]
