"""Plots written to files: scatter/density of draws with exact contours, trace plots.

Figures are drawn on matplotlib's Agg canvas directly (``Figure`` + ``FigureCanvasAgg``, no
pyplot), so they work headless and leave the user's backend and pyplot state alone.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from torch import Tensor

__all__ = ["plot_samples", "plot_traces"]

MAX_SCATTER = 5000  # points drawn in a scatter plot (a random subset of the draws)


def plot_samples(
    samples: Tensor,
    path: str | Path,
    log_density: Callable[[Tensor], Tensor] | None = None,
    title: str = "",
    labels: tuple[str, str] = ("x[0]", "x[1]"),
) -> Path:
    """Scatter and 2-D histogram of the first two coordinates of ``samples`` (``[N, d]``, or
    ``[draws, chains, *event]`` pooled over draws and chains), with contours of
    ``log_density([N, 2]) -> [N]`` (the exact marginal density of those coordinates)."""
    xy = samples.detach().cpu().double()
    xy = xy.reshape(xy.shape[0] * xy.shape[1], -1) if xy.ndim >= 3 else xy.reshape(len(xy), -1)
    if xy.shape[1] < 2:
        raise ValueError(
            f"plot_samples needs at least 2 coordinates; got shape {tuple(samples.shape)}"
        )
    xy = xy[:, :2]
    lo, hi = torch.quantile(xy, 0.005, dim=0), torch.quantile(xy, 0.995, dim=0)
    pad = 0.15 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    subset = xy[
        torch.randperm(xy.shape[0], generator=torch.Generator().manual_seed(0))[:MAX_SCATTER]
    ]

    fig = _figure(figsize=(10, 4.5))
    ax_scatter, ax_hist = fig.subplots(1, 2)
    ax_scatter.scatter(subset[:, 0], subset[:, 1], s=2, alpha=0.4, color="tab:blue", lw=0)
    ax_hist.hist2d(
        xy[:, 0].numpy(),
        xy[:, 1].numpy(),
        bins=80,
        range=[[lo[0].item(), hi[0].item()], [lo[1].item(), hi[1].item()]],
        cmap="viridis",
        density=True,
    )
    if log_density is not None:
        gx, gy = torch.meshgrid(
            torch.linspace(lo[0], hi[0], 200, dtype=torch.float64),
            torch.linspace(lo[1], hi[1], 200, dtype=torch.float64),
            indexing="xy",
        )
        grid = torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=1)
        with torch.no_grad():
            density = log_density(grid).double().exp().reshape(gx.shape)
        levels = _mass_levels(density, masses=(0.99, 0.9, 0.5))
        for ax in (ax_scatter, ax_hist):
            ax.contour(
                gx.numpy(),
                gy.numpy(),
                density.numpy(),
                levels=levels,
                colors="tab:red",
                linewidths=1.0,
            )
    for ax in (ax_scatter, ax_hist):
        ax.set(
            xlim=(lo[0].item(), hi[0].item()),
            ylim=(lo[1].item(), hi[1].item()),
            xlabel=labels[0],
            ylabel=labels[1],
        )
    ax_scatter.set_title(
        f"{title} draws" + (" (red: exact 50/90/99% regions)" if log_density is not None else "")
    )
    ax_hist.set_title("density of draws")
    return _save(fig, path)


def _mass_levels(density: Tensor, masses: tuple[float, ...]) -> list[float]:
    """Density thresholds whose super-level sets hold the given probability ``masses`` on the
    grid (highest-density regions), in increasing order for ``contour``."""
    values = density.reshape(-1).sort(descending=True).values
    cumulative = values.cumsum(0) / values.sum()
    levels = sorted(
        {
            values[torch.searchsorted(cumulative, m).clamp(max=len(values) - 1)].item()
            for m in masses
        }
    )
    return [level for level in levels if level > 0] or [values[0].item() / 2]


def plot_traces(
    samples: Tensor, path: str | Path, num_coords: int = 4, max_chains: int = 8, name: str = "x"
) -> Path:
    """Trace plots of the first ``num_coords`` coordinates of ``samples [draws, chains, *event]``
    for the first ``max_chains`` chains."""
    if samples.ndim < 2:
        raise ValueError(f"plot_traces needs [draws, chains, *event]; got {tuple(samples.shape)}")
    draws = samples.detach().reshape(samples.shape[0], samples.shape[1], -1).cpu()
    num_coords = min(num_coords, draws.shape[2])
    fig = _figure(figsize=(10, 1.8 * num_coords + 0.5))
    axes = fig.subplots(num_coords, 1, sharex=True, squeeze=False)
    for k, ax in enumerate(axes[:, 0]):
        ax.plot(draws[:, :max_chains, k].numpy(), lw=0.5, alpha=0.8)
        ax.set_ylabel(f"{name}[{k}]")
    axes[-1, 0].set_xlabel("draw")
    axes[0, 0].set_title(f"traces of {min(max_chains, draws.shape[1])} chains")
    return _save(fig, path)


def _figure(figsize: tuple[float, float]) -> Figure:
    """A figure on its own Agg canvas: no pyplot, no global backend."""
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path
