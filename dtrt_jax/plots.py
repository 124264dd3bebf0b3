"""Figures (impure shell: matplotlib, files). Every function writes a PNG atomically and returns its path."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dtrt_jax.fileio import atomic_path


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | os.PathLike, dpi: int = 130) -> Path:
    """Save a matplotlib figure atomically as PNG and close it."""
    plt = _plt()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format="png")
    plt.close(fig)
    return Path(path)


def plot_trajectories(ts, path: str | os.PathLike, n: int = 12, seed: int = 0) -> Path:
    """Sample trajectories of a TrajectorySet: 3-D paths, top view (x-y), and speed over time."""
    plt = _plt()
    rng = np.random.default_rng(seed)
    idx = rng.choice(ts.n, size=min(n, ts.n), replace=False)
    fig = plt.figure(figsize=(15, 4.6))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax_top = fig.add_subplot(1, 3, 2)
    ax_v = fig.add_subplot(1, 3, 3)
    colors = plt.cm.viridis(np.linspace(0, 1, len(idx)))
    for c, i in zip(colors, idx, strict=True):
        p = ts.positions(int(i))
        t = np.arange(len(p)) / ts.frequency
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=c, lw=1.2)
        ax3.scatter(*p[0], color=c, marker="o", s=12)
        ax3.scatter(*p[-1], color=c, marker="x", s=18)
        ax_top.plot(p[:, 0], p[:, 1], color=c, lw=1.2)
        ax_top.scatter(p[-1, 0], p[-1, 1], color=c, marker="x", s=18)
        speed = np.linalg.norm(np.diff(p, axis=0), axis=1) * ts.frequency
        ax_v.plot(t[1:], speed, color=c, lw=1.0)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.set_title("end-effector paths (o start, x end)")
    ax_top.set_aspect("equal")
    ax_top.set_xlabel("x [m]")
    ax_top.set_ylabel("y [m]")
    ax_top.set_title("top view")
    ax_v.set_xlabel("time [s]")
    ax_v.set_ylabel("speed [m/s]")
    ax_v.set_title(f"speed ({ts.frequency} Hz samples)")
    fig.suptitle(f"{len(idx)} of {ts.n} trajectories ({ts.source})")
    return save_figure(fig, path)


def plot_prediction(history: np.ndarray, most_likely: np.ndarray, samples: np.ndarray, path) -> Path:
    """History (T, 3), most-likely future (T_fut, 3) and samples (N, T_fut, 3): top and side views."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    for ax, (i, j, name) in zip(axes, ((0, 1, "top view (x-y)"), (0, 2, "side view (x-z)")), strict=True):
        for s in samples:
            ax.plot(
                np.r_[history[-1, i], s[:, i]],
                np.r_[history[-1, j], s[:, j]],
                color="tab:orange",
                alpha=0.25,
                lw=0.8,
            )
        ax.plot(history[:, i], history[:, j], "o-", color="k", ms=3, lw=1.2, label="history")
        ax.plot(
            np.r_[history[-1, i], most_likely[:, i]],
            np.r_[history[-1, j], most_likely[:, j]],
            "s-",
            color="tab:blue",
            ms=3,
            lw=1.5,
            label="most likely",
        )
        if len(samples):
            ax.plot([], [], color="tab:orange", alpha=0.6, label=f"{len(samples)} samples")
        ax.set_title(name)
        ax.set_xlabel("xyz"[i] + " [m]")
        ax.set_ylabel("xyz"[j] + " [m]")
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def plot_prediction_grid(w, most_likely: np.ndarray, samples: np.ndarray, path, title: str = "") -> Path:
    """Windows (past, ground truth) with most-likely predictions (B, T_fut, 3) and samples (B, N, T_fut, 3),
    relative to the last observed point, as top views (mm)."""
    plt = _plt()
    B = most_likely.shape[0]
    cols = min(B, 3)
    rows = int(np.ceil(B / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    past, fut = np.asarray(w.past_pos) * 1e3, np.asarray(w.fut_pos) * 1e3
    for b, ax in enumerate(axes.flat):
        if b >= B:
            ax.axis("off")
            continue
        for s in samples[b] * 1e3:
            ax.plot(np.r_[0, s[:, 0]], np.r_[0, s[:, 1]], color="tab:orange", alpha=0.25, lw=0.8)
        ax.plot(past[b, :, 0], past[b, :, 1], "o-", color="k", ms=3, label="past")
        ax.plot(
            np.r_[0, fut[b, :, 0]],
            np.r_[0, fut[b, :, 1]],
            "o-",
            color="tab:green",
            ms=3,
            label="ground truth",
        )
        ml = most_likely[b] * 1e3
        ax.plot(np.r_[0, ml[:, 0]], np.r_[0, ml[:, 1]], "s-", color="tab:blue", ms=3, label="most likely")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
    axes.flat[0].plot([], [], color="tab:orange", alpha=0.6, label=f"{samples.shape[1]} samples")
    axes.flat[0].legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
