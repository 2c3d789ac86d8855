"""``cm-bnb evaluate --plots``: the figures of an evaluation (matplotlib, Agg).

:func:`write_plots` draws ``omega.png`` (each method's three components of omega against
the ground truth) and ``eps.png`` (the error eps of every window over time, Fig. 5 style).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cm_bnb_ros.errors import ConfigError

__all__ = ["write_plots"]

DEG = 180.0 / np.pi


def write_plots(evals: list[Any], gt: Any, out_dir: str | Path) -> list[str]:
    """Write ``omega.png`` (the three components of omega of every method against the
    ground truth, over time) and ``eps.png`` (eps per window over time, Fig. 5 style) into
    ``out_dir`` (created if missing); returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = Path(out_dir).expanduser()
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"cannot create --plots folder {d}: {e.strerror or e}") from None
    t0 = min(int(e.start_ns.min()) for e in evals)
    t1 = max(int(e.t_ns.max()) for e in evals)
    pad = max((t1 - t0) // 20, 5_000_000)
    tr = gt.track
    sel = (tr.t_ns >= t0 - pad) & (tr.t_ns <= t1 + pad)
    if np.count_nonzero(sel) < 2:
        gt_t = np.linspace(t0 - pad, t1 + pad, 200).astype(np.int64)
        gt_w = tr.interpolate(gt_t)
    else:
        gt_t, gt_w = tr.t_ns[sel], tr.omega[sel]
    step = max(1, gt_t.size // 5000)
    gt_t, gt_w = gt_t[::step], gt_w[::step]

    def rel(t):
        return (np.asarray(t, np.float64) - t0) / 1e9

    xlabel = f"time - {t0 / 1e9:.3f} s [s]"
    paths = []
    fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True, constrained_layout=True)
    for k, ax in enumerate(axes):
        ax.plot(rel(gt_t), gt_w[:, k] * DEG, color="black", lw=1.5, label="ground truth")
        for e in evals:
            ax.plot(rel(e.t_ns), e.omega[:, k] * DEG, marker="o", ms=3, lw=0.8, label=e.label)
        ax.set_ylabel(f"$\\omega_{'xyz'[k]}$ [deg/s]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title("angular velocity (camera frame): estimates vs ground truth")
    axes[-1].set_xlabel(xlabel)
    p = d / "omega.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(str(p))

    fig, ax = plt.subplots(figsize=(10, 3.8), constrained_layout=True)
    for e in evals:
        ax.plot(rel(e.t_ns), e.eps * DEG, marker="o", ms=3, lw=0.8,
                label=f"{e.label} (AVG {e.eps.mean() * DEG:.2f})")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(r"$\epsilon = \|\bar\omega - \hat\omega\|$ [deg/s]")
    ax.set_title(r"error $\epsilon$ of every window")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    p = d / "eps.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(str(p))
    return paths
