"""Matplotlib figures of the maze: layout, value maps and policy quivers.

Every function draws on a given axis and returns it (no ``plt.show``; safe under the Agg
backend). Coordinates are maze coordinates ``(x, y)`` in ``[0, 1]^2`` with ``y`` up; value grids
are indexed ``[iy, ix]`` with ``iy`` upwards (as in ``rljc_jax.envs.maze.ground_truth``). To draw on
the tapestry image instead, map ``(x, y)`` to pixel ``(col, row) = (x * 1280, (1 - y) * 1280)``.
"""

from __future__ import annotations

import numpy as np

from .dynamics import MazeParams

__all__ = ["draw_maze", "plot_value_map", "plot_policy", "plot_trajectories"]


def draw_maze(ax, params: MazeParams, wall_color="tab:blue", exit_color="tab:red"):
    """Walls as solid lines, exits as boxes with a cross (paper Fig. 2a), the square's border."""
    ax.plot([0, 1, 1, 0, 0], [0, 0, 1, 1, 0], color="black", lw=1.0)
    for x0, y0, x1, y1 in np.asarray(params.walls):
        ax.plot([x0, x1], [y0, y1], color=wall_color, lw=2.5, solid_capstyle="butt")
    for xmin, ymin, xmax, ymax in np.asarray(params.exits):
        ax.plot(
            [xmin, xmax, xmax, xmin, xmin], [ymin, ymin, ymax, ymax, ymin], color=exit_color, lw=1.5
        )
        ax.plot([xmin, xmax], [ymin, ymax], color=exit_color, lw=1.0)
        ax.plot([xmin, xmax], [ymax, ymin], color=exit_color, lw=1.0)
    ax.set_xlim(-0.01, 1.01)
    ax.set_ylim(-0.01, 1.01)
    ax.set_aspect("equal")
    return ax


def plot_value_map(ax, values_grid, params: MazeParams | None = None, cmap="gray", **kwargs):
    """Show ``values_grid float[ny, nx]`` (``[iy, ix]``, ``iy`` up) over the square; brighter =
    greater (paper Fig. 3). Extra kwargs go to ``imshow``; the colorbar is left to the caller."""
    values = np.asarray(values_grid, dtype=float)
    ax.imshow(values, origin="lower", extent=(0, 1, 0, 1), cmap=cmap, **kwargs)
    if params is not None:
        draw_maze(ax, params)
    return ax


def plot_policy(ax, positions, headings, params: MazeParams | None = None, length=0.03, **kwargs):
    """Quiver of ``headings float[m]`` (degrees) at ``positions float[m, 2]`` (paper Fig. 2b)."""
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    rad = np.deg2rad(np.asarray(headings, dtype=float).reshape(-1))
    kwargs.setdefault("color", "black")
    ax.quiver(
        pos[:, 0],
        pos[:, 1],
        length * np.cos(rad),
        length * np.sin(rad),
        angles="xy",
        scale_units="xy",
        scale=1.0,
        width=0.003,
        **kwargs,
    )
    if params is not None:
        draw_maze(ax, params)
    return ax


def plot_trajectories(ax, trajectory, params: MazeParams | None = None, max_paths=20, **kwargs):
    """Paths ``trajectory float[T + 1, m, 2]`` (as from ``rollout(..., trajectory=True)``)."""
    traj = np.asarray(trajectory, dtype=float)
    kwargs.setdefault("lw", 0.8)
    for i in range(min(max_paths, traj.shape[1])):
        ax.plot(traj[:, i, 0], traj[:, i, 1], **kwargs)
        ax.plot(traj[0, i, 0], traj[0, i, 1], "o", ms=2, color="black")
    if params is not None:
        draw_maze(ax, params)
    return ax
