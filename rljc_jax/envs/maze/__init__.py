"""The paper's maze task (section 4): vectorized dynamics (``dynamics``), ground truth
(``ground_truth``), closed-loop evaluation (``evaluate``) and figures (``plots``).

The package namespace re-exports the dynamics; the other modules are imported by name.
Depends on nothing in ``rljc_jax`` but ``fixed_point``.
"""

from .dynamics import (
    EXIT_REWARD,
    GAMMA,
    MAZES,
    NOT_REACHED,
    MazeParams,
    RandomTransitions,
    RolloutResult,
    collect_discrete,
    collect_policy,
    collect_random,
    get_maze,
    hard_maze,
    is_free,
    make_maze,
    paper_maze,
    random_policy,
    reset,
    reset_batch,
    resolve_move,
    rollout,
    sample_free_positions,
    segments_intersect,
    small_maze,
    step,
    step_batch,
    validate_maze,
)

__all__ = [
    "EXIT_REWARD",
    "GAMMA",
    "MAZES",
    "NOT_REACHED",
    "MazeParams",
    "RandomTransitions",
    "RolloutResult",
    "collect_discrete",
    "collect_policy",
    "collect_random",
    "get_maze",
    "hard_maze",
    "is_free",
    "make_maze",
    "paper_maze",
    "random_policy",
    "reset",
    "reset_batch",
    "resolve_move",
    "rollout",
    "sample_free_positions",
    "segments_intersect",
    "small_maze",
    "step",
    "step_batch",
    "validate_maze",
]
