"""Plots: each function draws on the given axis and returns it (Agg backend)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rljc_jax.envs.maze import paper_maze  # noqa: E402
from rljc_jax.envs.maze.plots import draw_maze, plot_policy, plot_trajectories, plot_value_map  # noqa: E402


def test_plots_draw_and_return_axis():
    params = paper_maze()
    fig, axes = plt.subplots(1, 4)
    try:
        ax = draw_maze(axes[0], params)
        assert ax is axes[0]
        # border + one line per wall + (box + 2 diagonals) per exit
        assert len(ax.lines) == 1 + params.walls.shape[0] + 3 * params.exits.shape[0]
        values = np.arange(50 * 50, dtype=float).reshape(50, 50)
        ax = plot_value_map(axes[1], values, params)
        assert ax is axes[1] and len(ax.images) == 1
        np.testing.assert_array_equal(np.asarray(ax.images[0].get_array()), values)
        assert ax.images[0].origin == "lower"
        pos = np.array([[0.2, 0.2], [0.5, 0.5], [0.8, 0.3]])
        ax = plot_policy(axes[2], pos, np.array([0.0, 90.0, 180.0]), params)
        assert ax is axes[2] and len(ax.collections) == 1
        uv = np.column_stack([ax.collections[0].U, ax.collections[0].V])
        np.testing.assert_allclose(uv, 0.03 * np.array([[1, 0], [0, 1], [-1, 0]]), atol=1e-12)
        traj = np.random.default_rng(0).random((5, 3, 2))
        ax = plot_trajectories(axes[3], traj, params)
        assert ax is axes[3]
        fig.canvas.draw()
    finally:
        plt.close(fig)
