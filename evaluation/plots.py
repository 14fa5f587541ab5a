"""Pictures of a mission: the weed map, the ground truth, the flown path and the metric curves."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

if TYPE_CHECKING:
    from collections.abc import Sequence
    from pathlib import Path

    from numpy.typing import NDArray

__all__ = ["plot_mission"]


def plot_mission(
    path: Path,
    probabilities: NDArray[np.float64],
    extent_m: tuple[float, float],
    samples: Sequence[dict[str, Any]],
    flown: Sequence[Sequence[float]],
    truth: NDArray[np.bool_] | None = None,
    title: str = "",
) -> Path:
    """Write a 2 x 3 figure to ``path``: map, truth, path with altitude; entropy, rate, F2."""
    width, height = extent_m
    extent = (0.0, width, 0.0, height)
    fig, axes = plt.subplots(2, 3, figsize=(15, 9), constrained_layout=True)
    ax = axes[0, 0]
    im = ax.imshow(probabilities, origin="lower", extent=extent, cmap="RdYlGn_r", vmin=0, vmax=1)
    fig.colorbar(im, ax=ax, label="P(weed)")
    ax.set_title("weed map")
    ax = axes[0, 1]
    if truth is not None:
        ax.imshow(truth, origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=1)
        ax.set_title(f"ground truth ({int(truth.sum())} weed cells)")
    else:
        ax.set_title("ground truth: not known")
    ax = axes[0, 2]
    ax.imshow(probabilities, origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=1, alpha=0.4)
    if len(flown):
        p = np.asarray(flown, dtype=float)
        sc = ax.scatter(p[:, 1], p[:, 2], c=p[:, 3], s=4, cmap="viridis")
        ax.plot(p[:, 1], p[:, 2], lw=0.5, color="k", alpha=0.4)
        fig.colorbar(sc, ax=ax, label="altitude (m)")
        m = [s for s in samples if s.get("measured", True)]
        if m:
            ax.scatter([s["x_m"] for s in m], [s["y_m"] for s in m], marker="x", c="r", s=18,
                       label="measurements")
            ax.legend(loc="upper right", fontsize=8)
    ax.set_xlim(-2, width + 2)
    ax.set_ylim(-2, height + 2)
    ax.set_title("flown path")
    for a in axes[0]:
        a.set_xlabel("x east (m)")
        a.set_ylabel("y north (m)")
        a.set_aspect("equal")
    t = [s["time_s"] for s in samples]
    for a, key, label in (
        (axes[1, 0], "entropy", "map entropy (nats)"),
        (axes[1, 1], "classification_rate", "classification rate"),
        (axes[1, 2], "f2", "F2 score (classified cells)"),
    ):
        a.step(t, [s[key] for s in samples], where="post")
        a.set_xlabel("mission time (s)")
        a.set_ylabel(label)
        a.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
