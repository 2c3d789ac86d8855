"""Write bags/synthetic_window_128x96.txt, the README's demo window (deterministic).

128x96 pinhole camera (fx = fy = 100, cx = 63.5, cy = 47.5, no distortion), 400 events over
20 ms of a camera rotating at omega = (2.0, -3.0, 1.5) rad/s over six straight edges with
5 % noise events, rounded to pixels; lines 't x y p' as in the Event Camera Dataset.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from cm_bnb_ros.core.model.camera import CameraModel  # noqa: E402
from cm_bnb_ros.core.model.synthetic import synthetic_events  # noqa: E402

cam = CameraModel(100.0, 100.0, 63.5, 47.5, 128, 96)
t, x, y, p = synthetic_events(cam, [2.0, -3.0, 1.5], 400, 0.02, n_segments=6, noise_fraction=0.05, seed=21)
out = REPO / "bags" / "synthetic_window_128x96.txt"
with out.open("w") as f:
    f.write("# t x y p; synthetic, omega = (2.0, -3.0, 1.5) rad/s; see scripts/make_demo_window.py\n")
    np.savetxt(f, np.c_[t + 100.0, x, y, p], fmt=["%.9f", "%d", "%d", "%d"])
print(out)
