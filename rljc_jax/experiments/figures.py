"""Figures of ``rljc train``: Fig. 2b (policy), Fig. 3 (values), growth, tapestry with the maze.

Every function writes one PNG with the Agg backend and closes its figure.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rljc_jax.envs import MazeParams  # noqa: E402
from rljc_jax.envs.maze.plots import draw_maze, plot_policy, plot_value_map  # noqa: E402

__all__ = ["save_policy", "save_values", "save_growth", "save_tapestry"]


def _save(fig, path) -> None:
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def save_policy(path, positions, headings, params: MazeParams, title: str) -> None:
    """Greedy heading arrows at regularly spaced points (paper Fig. 2b)."""
    fig, ax = plt.subplots(figsize=(6, 6))
    plot_policy(ax, positions, headings, params, length=0.025)
    ax.set_title(title)
    _save(fig, path)


def save_values(path, panels: list[tuple[str, np.ndarray]], params: MazeParams) -> None:
    """Value maps side by side (paper Fig. 3), brighter = greater, each with its colorbar."""
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4.6))
    for ax, (title, grid) in zip(np.atleast_1d(axes), panels, strict=True):
        plot_value_map(ax, grid, params)
        fig.colorbar(ax.images[0], ax=ax, fraction=0.046, pad=0.04)
        ax.set_title(title)
    _save(fig, path)


def save_growth(path, history) -> None:
    """Joint classes, aliased classes and cumulative visual / action tests per outer iteration."""
    it = np.array([h.iteration for h in history])
    leaves = np.array([h.n_leaves for h in history])
    aliased = np.array([h.n_aliased for h in history])
    visual = np.cumsum([h.splits_percept for h in history])
    action = np.cumsum([h.splits_action for h in history])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(it, leaves, label="joint classes (before the split)")
    ax.plot(it, aliased, label="aliased classes")
    ax.plot(it, visual, label="visual tests (cumulative)")
    ax.plot(it, action, label="action tests (cumulative)")
    ax.set_xlabel("outer iteration k")
    ax.set_ylabel("count")
    ax.legend()
    ax.grid(alpha=0.3)
    _save(fig, path)


def save_tapestry(path, tapestry_bgr: np.ndarray, params: MazeParams) -> None:
    """The tapestry (row = 1280 (1 - y)) with the maze's walls and exits drawn over it."""
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.imshow(tapestry_bgr[::2, ::2, ::-1], extent=(0, 1, 0, 1), origin="upper")
    draw_maze(ax, params, wall_color="white", exit_color="red")
    ax.set_title("tapestry and maze (walls of glass in white, exits in red)")
    _save(fig, path)
