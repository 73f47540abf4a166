"""Gymnasium tasks as data sources: ``collect`` a database, ``evaluate`` a model in the real task.

Any Gymnasium environment, given by its id (``"Pendulum-v1"``) or as an instance, whose action
space is a bounded ``Box``::

    from rljc_jax.envs import gym as rg

    data = rg.collect("Pendulum-v1", 10_000, seed=0)               # uniform random torques
    car = rg.collect("MountainCarContinuous-v0", 10_000, seed=0, starts="uniform")
    config = rj.FOREST_CONFIG.replace(gamma=0.95, alpha=0.9)      # the recipe for real percepts
    model = rj.fit_forest(data, config, 30, cuts="random", bootstrap=False, self_loops="stay")
    scores = rg.evaluate(model, "Pendulum-v1", episodes=20, seed=1)  # scores["return_mean"]

Gymnasium is the optional ``gym`` extra (``pip install -e ".[gym]"``, MuJoCo included); this
module imports it when a function needs it. An instance is never stepped itself: every
sub-environment is a deep copy of it.

Shapes (``n`` interactions, ``d`` the observation's flattened size, ``a`` the action's):

- state percepts: ``Percepts(real=float32[n, d])``, the observation flattened;
- pixel percepts (:func:`pixel_sensor`): ``Percepts(bits=int32[n, V])``, the visual-word ids
  of each rendered frame, sorted, ``-1`` = padding, ``V`` the sensor's vocabulary size (no frame
  can hold more words); with two frames a percept (``history=2``) ``int32[n, 2V]``, the words
  of the frame before it as ids ``V .. 2V - 1``;
- ``action: float32[n, a]`` within the box, ``reward: float32[n]``, ``done: bool[n]``.

Episodes and seeds. Both functions (``collect`` with ``starts="reset"``, the default) step
``gymnasium.vector.SyncVectorEnv`` (next-step autoreset): sub-environment ``i`` is reset with
seed ``seed + i`` once, and later episodes continue its own random stream, so a seed fixes
every episode. ``collect`` draws from
``numpy.random.default_rng(seed)``, at every vector step, the random actions
``uniform(low, high, (num_envs, a))`` and, when it follows a policy, the exploration draws
``random(num_envs)`` (``< epsilon``: the random action). ``done`` is termination only: a
time-limit truncation is not terminal (the value of its next state is bootstrapped), and every
interaction's ``next_obs`` is the observation its step returned (at an episode's end the true
final observation, never the next episode's first); the vector step that resets a finished
sub-environment makes no interaction. The interactions are in step order, sub-environments in
order within a step, the first ``n`` kept.

Uniform starts (``collect(..., starts="uniform")``). A task whose reward is sparse
(``MountainCarContinuous-v0``: +100 at the goal, which random actions from the reset states
seldom reach) is better covered by interactions from states drawn over its whole state space.
Each interaction then starts from a state drawn uniformly from the task's state box, set on
the unwrapped environment (``env.unwrapped.state = state``), and is one step of the unwrapped
environment: ``obs`` is the observation of the set state, ``next_obs`` the step's, and ``done``
its termination (no episode, so no truncation). The state box is the task's own, for the tasks
whose state is known (:data:`UNIFORM_STARTS`, by id or as an instance of the same class; any
other is refused):

- ``MountainCarContinuous-v0``: the observation box (position in ``[-1.2, 0.6]``, velocity in
  ``[-0.07, 0.07]``); the observation is the state;
- ``Pendulum-v1``: theta in ``[-pi, pi]``, theta-dot in ``[-max_speed, max_speed]`` (``[-8,
  8]``); the observation is ``(cos theta, sin theta, theta-dot)``.

The environment is reset once with ``seed``, and ``numpy.random.default_rng(seed)`` draws, for
each block of ``num_envs`` interactions, the states ``uniform(low, high, (num_envs, s))``
(rounded to float32, then set), the random actions ``uniform(low, high, (num_envs, a))`` and,
with a policy, the exploration draws ``random(num_envs)``; the policy is called once a block.
So a seed fixes the data, and ``collect(n)`` is the start of ``collect(n')`` for ``n < n'``.

MuJoCo tasks (the ``gym`` extra's ``mujoco``; no screen needed for state percepts) take reset
starts only, like any task outside :data:`UNIFORM_STARTS`:

- ``InvertedPendulum-v5``: ``d = 4`` (cart position, pole angle, their velocities), one force
  in ``[-3, 3]``; reward 1 a step while the pole stands, 0 on the step that terminates (the
  angle past 0.2 rad), 1000-step episodes. Random forces from the reset states (every
  coordinate within 0.01 of rest) fall in about 6 steps, so 10,000 interactions are some 1,600
  short episodes near the upright state, about one in six of them terminal;
- ``Reacher-v5``: ``d = 10`` (the two joints' cos, sin and velocities, the target's position,
  the fingertip's offset from it), two torques in ``[-1, 1]``; reward minus the fingertip's
  distance to the target after the step, less the squared action; never terminal, truncated
  at 50 steps, so every ``done`` is False.

Pixel percepts of a MuJoCo task (:func:`pixel_sensor`) need an OpenGL back end (``MUJOCO_GL=egl``
or ``osmesa`` on a machine without a screen) and are not tested.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import jax
import numpy as np

from rljc_jax.qmodel import QModel
from rljc_jax.types import Percepts, Transitions
from rljc_jax.vision.sift import Vocabulary, build_vocabulary, percepts_from_images

__all__ = ["FrameSensor", "collect", "evaluate", "pixel_sensor", "action_box", "UNIFORM_STARTS"]

INSTALL = 'rljc_jax.envs.gym needs Gymnasium: pip install -e ".[gym]"'

UNIFORM_STARTS = ("MountainCarContinuous-v0", "Pendulum-v1")
"""The tasks whose interactions :func:`collect` can start from uniformly drawn states."""

Starts = Literal["reset", "uniform"]
"""Where :func:`collect`'s interactions start: along episodes from the task's reset states, or
each from a state drawn uniformly from the task's state box (the module docstring)."""

Policy = Callable[[np.ndarray], Any]
"""A policy as a callable: ``float32[m, d]`` observations (flattened) -> ``[m, a]`` actions."""


def _gymnasium() -> Any:
    try:
        import gymnasium
    except ImportError:
        raise ImportError(INSTALL) from None
    return gymnasium


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


@dataclass(frozen=True)
class _Task:
    """An environment to make: its label, a factory and its spaces' facts."""

    label: str  # the id (or the instance's class) that errors name
    make: Callable[[], Any]
    low: np.ndarray  # float32[a]
    high: np.ndarray  # float32[a]
    obs_dim: int
    time_limit: int | None


def _task(env: Any, max_episode_steps: int | None = None, render: bool = False) -> _Task:
    """Check ``env`` (an id or an instance) and how to make its sub-environments."""
    gym = _gymnasium()
    kwargs: dict[str, Any] = {"render_mode": "rgb_array"} if render else {}
    if isinstance(env, str):
        label = env
        if max_episode_steps is not None:
            kwargs["max_episode_steps"] = int(max_episode_steps)
        try:
            probe = gym.make(env, **kwargs)
        except (gym.error.Error, ImportError) as e:
            raise ValueError(f"Gymnasium environment {env!r}: {_one_line(e)}") from None

        def make() -> Any:
            return gym.make(env, **kwargs)
    elif isinstance(env, gym.Env):
        probe = env
        label = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
        if render and env.render_mode != "rgb_array":
            raise ValueError(
                f"Gymnasium environment {label!r}: pixel percepts need "
                f"render_mode='rgb_array', got {env.render_mode!r}"
            )

        def make() -> Any:
            made = copy.deepcopy(env)
            if max_episode_steps is not None:
                made = gym.wrappers.TimeLimit(made, int(max_episode_steps))
            return made
    else:
        raise TypeError(f"env must be a Gymnasium id or Env, got {type(env).__name__}")
    spaces = gym.spaces
    action, obs = probe.action_space, probe.observation_space
    if isinstance(action, (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)):
        raise ValueError(
            f"Gymnasium environment {label!r} has a discrete action space "
            f"({action}): RLJC needs a Box of continuous actions (RLVC, "
            "rj.fit_rlvc, takes discrete ones)"
        )
    if not isinstance(action, spaces.Box):
        raise ValueError(
            f"Gymnasium environment {label!r}: the action space must be a Box, got {action}"
        )
    low = np.asarray(action.low, np.float32).reshape(-1)
    high = np.asarray(action.high, np.float32).reshape(-1)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(
            f"Gymnasium environment {label!r}: the action box must be bounded, got {action}"
        )
    if not isinstance(obs, spaces.Box):
        raise ValueError(
            f"Gymnasium environment {label!r}: the observation space must be a "
            f"flat Box, got {obs} (gymnasium.wrappers.FlattenObservation "
            "flattens it)"
        )
    limit = probe.spec.max_episode_steps if probe.spec is not None else None
    if max_episode_steps is not None:
        limit = int(max_episode_steps)
    if probe is not env:
        probe.close()
    return _Task(label, make, low, high, int(np.prod(obs.shape)), limit)


def action_box(env: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)``, ``float32[a]`` each: the action box of ``env`` (an id or an instance)."""
    task = _task(env)
    return task.low, task.high


def _vector(task: _Task, num_envs: int) -> Any:
    gym = _gymnasium()
    return gym.vector.SyncVectorEnv(
        [task.make] * num_envs, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP
    )


# --------------------------------------------------------------------------- pixel percepts
@dataclass(frozen=True)
class FrameSensor:
    """Rendered frames -> the ids of the visual words they show (the vocabulary's Eq. 11)."""

    vocab: Vocabulary
    """The visual words: SIFT features learnt from frames of the task."""
    size: int
    """Frames are resized to ``size`` x ``size`` pixels before SIFT."""
    history: int = 1
    """Frames per percept: 1, the frame; 2, the frame and the one before it (the words of the
    earlier frame are ids ``V .. 2V - 1``), so that a motion is seen. An episode's first
    frame counts as its own predecessor (at rest)."""
    cells: int = 1
    """Where a feature is seen: 1, anywhere in the frame (the paper's words); more, a feature
    in each cell of a ``cells`` x ``cells`` grid over the frame is a word of its own
    (``vision.sift.match_in_cells``), so that a part's place shows (SIFT's descriptors turn
    with the part)."""

    @property
    def frame_width(self) -> int:
        """``V``: the padded width of one frame's ids, the number of words (no frame holds
        more): the vocabulary's size times ``cells**2``."""
        return max(self.vocab.size * self.cells**2, 1)

    @property
    def width(self) -> int:
        """The padded width of a percept's ids: ``history * V``."""
        return self.history * self.frame_width

    def words(self, frames: Sequence[np.ndarray]) -> np.ndarray:
        """``uint8[H, W, 3]`` RGB frames -> each frame's word ids ``int32[m, V]``."""
        images = [self.image(f) for f in frames]
        return percepts_from_images(images, self.vocab, self.frame_width, self.cells).bits

    def percepts(self, now: np.ndarray, before: np.ndarray | None = None) -> np.ndarray:
        """The percepts ``int32[m, width]`` of frames whose ids are ``now`` (``words``), after
        frames ``before`` (history 2; ``None``: at rest, each frame its own predecessor):
        sorted ids, ``-1`` padding last."""
        if self.history == 1:
            return now
        before = now if before is None else before
        both = np.concatenate([now, np.where(before >= 0, before + self.frame_width, -1)], 1)
        top = np.iinfo(np.int32).max
        both = np.sort(np.where(both >= 0, both, top), axis=1)
        return np.where(both == top, -1, both).astype(np.int32)

    def __call__(self, frames: Sequence[np.ndarray]) -> Percepts:
        """``uint8[H, W, 3]`` RGB frames (at rest) -> ``Percepts(bits=int32[m, width])``."""
        return Percepts(bits=self.percepts(self.words(frames)))

    def image(self, frame: np.ndarray) -> np.ndarray:
        """One RGB frame as SIFT sees it: ``uint8[size, size, 3]`` BGR."""
        return _image(frame, self.size)


def _image(frame: np.ndarray, size: int) -> np.ndarray:
    """An RGB frame resized to ``size`` x ``size`` (area interpolation), as BGR."""
    small = cv2.resize(np.asarray(frame), (size, size), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(small[:, :, ::-1])


def _montage(images: Sequence[np.ndarray], pad: int) -> np.ndarray:
    """The images in a grid, each framed by ``pad`` replicated border pixels (so that a SIFT
    feature of one image does not reach into its neighbour's)."""
    framed = [cv2.copyMakeBorder(im, pad, pad, pad, pad, cv2.BORDER_REPLICATE) for im in images]
    cols = math.ceil(math.sqrt(len(framed)))
    blank = np.full_like(framed[0], 255)
    framed += [blank] * (-len(framed) % cols)
    rows = [np.concatenate(framed[r : r + cols], axis=1) for r in range(0, len(framed), cols)]
    return np.concatenate(rows, axis=0)


def pixel_sensor(
    env: Any,
    seed: int,
    frames: int = 64,
    size: int = 64,
    epsilon: float | None = None,
    num_envs: int = 8,
    episode_steps: int | None = None,
    history: int = 1,
    cells: int = 1,
) -> FrameSensor:
    """A :class:`FrameSensor` whose vocabulary is learnt from ``frames`` frames of ``env``
    under uniform random actions (``render_mode="rgb_array"``); its percepts show ``history``
    frames (1, or 2: the frame and the one before it, :attr:`FrameSensor.history`), its words
    a feature in one of ``cells`` x ``cells`` places (:attr:`FrameSensor.cells`; 1: anywhere).

    The frames (each resized to ``size`` x ``size``) are tiled in one image, and the
    vocabulary is :func:`rljc_jax.vision.build_vocabulary`'s of that image (SIFT, then the
    distinct features under ``epsilon``). Deterministic under ``seed``; ``num_envs`` and
    ``episode_steps`` as for :func:`collect`.
    """
    if frames < 1:
        raise ValueError(f"pixel_sensor: frames must be >= 1, got {frames}")
    if size < 16:
        raise ValueError(f"pixel_sensor: size must be >= 16 pixels, got {size}")
    if history not in (1, 2):
        raise ValueError(f"pixel_sensor: history must be 1 or 2 frames, got {history!r}")
    if isinstance(cells, bool) or not isinstance(cells, (int, np.integer)) or cells < 1:
        raise ValueError(f"pixel_sensor: cells must be an int >= 1, got {cells!r}")
    task = _task(env, episode_steps, render=True)
    images: list[np.ndarray] = []
    vec = _vector(task, _check_count("num_envs", num_envs, task.label))
    try:
        for step in _steps(vec, task, seed, None, 0.0, lambda fs: [_image(f, size) for f in fs]):
            images += step.seen
            if len(images) >= frames:
                break
    finally:
        vec.close()
    vocab = build_vocabulary(_montage(images[:frames], max(2, size // 8)), epsilon, cache=False)
    return FrameSensor(vocab, int(size), int(history), int(cells))


# --------------------------------------------------------------------------- stepping
@dataclass
class _Step:
    """One vector step: what each sub-environment saw, did and got."""

    obs: np.ndarray  # float32[m, d]
    action: np.ndarray  # float32[m, a]
    reward: np.ndarray  # float64[m], as the task gave it
    next_obs: np.ndarray  # float32[m, d]
    terminated: np.ndarray  # bool[m]
    truncated: np.ndarray  # bool[m]
    real: np.ndarray  # bool[m]: an interaction (False: the step reset a finished episode)
    info: dict
    seen: Any = None  # view(frames) of the frames rendered at obs (with a view)
    next_seen: Any = None  # ... and at next_obs


def _flat(obs: Any, m: int) -> np.ndarray:
    return np.asarray(obs, np.float32).reshape(m, -1)


def _steps(
    vec: Any,
    task: _Task,
    seed: int,
    act: Callable[[np.ndarray, Any], Any] | None,
    epsilon: float,
    view: Callable[[tuple], Any] | None = None,
    after: Callable[[Any, Any], Any] | None = None,
) -> Iterator[_Step]:
    """Step ``vec`` forever (the module docstring's seeds and draws). ``view(frames)``: what
    is kept of the frames rendered at each step (None: nothing is rendered); ``after(now,
    before)``: what is seen of a view after the previous one (``before`` ``None``: an
    episode's first); ``act(obs, seen)`` gives the policy's actions (None: uniform random
    ones)."""
    m, a = vec.num_envs, task.low.shape[0]
    rng = np.random.default_rng(seed)
    obs = _flat(vec.reset(seed=int(seed))[0], m)
    viewed = None if view is None else view(vec.render())
    seen = viewed if after is None else after(viewed, None)
    resetting = np.zeros(m, bool)
    while True:
        action = rng.uniform(task.low, task.high, (m, a)).astype(np.float32)
        if act is not None:
            explore = rng.random(m) < epsilon
            greedy = np.asarray(act(obs, seen), np.float32).reshape(m, a)
            greedy = np.clip(greedy, task.low, task.high)
            action = np.where(explore[:, None], action, greedy)
        next_obs, reward, terminated, truncated, info = vec.step(action)
        next_obs = _flat(next_obs, m)
        next_viewed = None if view is None else view(vec.render())
        next_seen = next_viewed
        if after is not None:  # a reset's frame follows none of its episode
            before = np.where(resetting.reshape((m,) + (1,) * (viewed.ndim - 1)), next_viewed,
                              viewed)  # fmt: skip
            next_seen = after(next_viewed, before)
        yield _Step(
            obs,
            action,
            np.asarray(reward, np.float64),
            next_obs,
            np.asarray(terminated, bool),
            np.asarray(truncated, bool),
            ~resetting,
            info,
            seen,
            next_seen,
        )
        resetting = np.asarray(terminated, bool) | np.asarray(truncated, bool)
        obs, seen, viewed = next_obs, next_seen, next_viewed


@dataclass(frozen=True)
class _StateBox:
    """The state space of a task whose unwrapped environment's ``state`` can be set."""

    low: np.ndarray  # float32[s]
    high: np.ndarray  # float32[s]
    observe: Callable[[Any], np.ndarray]  # the unwrapped env -> the observation of its state


def _state_box(unwrapped: Any, label: str) -> _StateBox:
    """The state box of one of :data:`UNIFORM_STARTS` (the exact classes; else one line)."""
    from gymnasium.envs.classic_control import continuous_mountain_car, pendulum

    kind = type(unwrapped)
    if kind is continuous_mountain_car.Continuous_MountainCarEnv:  # the observation is the state
        space = unwrapped.observation_space
        return _StateBox(
            np.asarray(space.low, np.float32),
            np.asarray(space.high, np.float32),
            lambda env: np.asarray(env.state, np.float32),
        )
    if kind is pendulum.PendulumEnv:  # (theta, theta-dot), seen as (cos, sin, theta-dot)
        speed = float(unwrapped.max_speed)
        return _StateBox(
            np.array([-np.pi, -speed], np.float32),
            np.array([np.pi, speed], np.float32),
            lambda env: np.asarray(env._get_obs(), np.float32),
        )
    raise ValueError(
        f"Gymnasium environment {label!r}: starts='uniform' draws the states of "
        f"{' and '.join(UNIFORM_STARTS)} only, not of {kind.__name__}"
    )


def _uniform_steps(
    unwrapped: Any,
    box: _StateBox,
    task: _Task,
    seed: int,
    act: Callable[[np.ndarray, Any], Any] | None,
    epsilon: float,
    m: int,
) -> Iterator[_Step]:
    """Blocks of ``m`` one-step interactions of ``unwrapped`` from uniformly drawn states, for
    ever (the module docstring's uniform starts and their draws)."""
    rng = np.random.default_rng(seed)
    s, a = box.low.shape[0], task.low.shape[0]

    def set_state(state: np.ndarray) -> None:
        unwrapped.state = state.astype(np.float64)  # as the task's reset sets it

    while True:
        states = rng.uniform(box.low, box.high, (m, s)).astype(np.float32)
        action = rng.uniform(task.low, task.high, (m, a)).astype(np.float32)
        obs = np.empty((m, task.obs_dim), np.float32)
        for i in range(m):
            set_state(states[i])
            obs[i] = box.observe(unwrapped).reshape(-1)
        if act is not None:
            explore = rng.random(m) < epsilon
            greedy = np.asarray(act(obs, None), np.float32).reshape(m, a)
            greedy = np.clip(greedy, task.low, task.high)
            action = np.where(explore[:, None], action, greedy)
        next_obs = np.empty_like(obs)
        reward, terminated = np.empty(m, np.float64), np.empty(m, bool)
        for i in range(m):
            set_state(states[i])
            nxt, reward[i], terminated[i], _, _ = unwrapped.step(action[i])
            next_obs[i] = np.asarray(nxt, np.float32).reshape(-1)
        no = np.zeros(m, bool)
        yield _Step(obs, action, reward, next_obs, terminated, no, ~no, {})


def _views(sensor: FrameSensor | None) -> tuple[Callable | None, Callable | None]:
    """``_steps``' ``view`` and ``after`` of pixel percepts through ``sensor`` (None: state
    percepts, nothing rendered)."""
    if sensor is None:
        return None, None
    return sensor.words, (sensor.percepts if sensor.history > 1 else None)


def _check_count(name: str, value: Any, label: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(
            f"Gymnasium environment {label!r}: {name} must be an int >= 1, got {value!r}"
        )
    return int(value)


def _policy(policy: QModel | Policy, pixels: bool) -> Callable[[np.ndarray, Any], Any]:
    """``act(obs, words)``: a model's jitted greedy policy on the percepts it was fitted on
    (the observation, or with ``pixels`` the frames' words), or a callable's actions on the
    observation."""
    if callable(getattr(policy, "policy_fn", None)):  # an rj.QModel
        greedy = jax.jit(policy.policy_fn())  # type: ignore[union-attr]
        if pixels:
            return lambda obs, words: greedy(words, None)
        return lambda obs, words: greedy(None, obs)
    if callable(policy):
        return lambda obs, words: policy(obs)
    raise TypeError(f"policy must be an rj.QModel or a callable, got {type(policy).__name__}")


def collect(
    env: Any,
    n: int,
    seed: int,
    policy: QModel | Policy | None = None,
    *,
    epsilon: float = 0.0,
    num_envs: int = 8,
    episode_steps: int | None = None,
    sensor: FrameSensor | None = None,
    starts: Starts = "reset",
) -> Transitions:
    """``n`` interactions with ``env`` (an id or an instance with a bounded ``Box`` action).

    Args:
      env: a Gymnasium id or ``gymnasium.Env``.
      n: interactions, >= 1.
      seed: fixes the reset seeds and every draw (module docstring).
      policy: None: actions uniform in the box; an :class:`rljc_jax.QModel`: its greedy action
        (its jitted ``policy_fn``, once per vector step for every sub-environment) on the
        percepts it is fitted on; a callable: ``float32[m, d]`` observations -> ``[m, a]``
        actions. Its actions are clipped to the box.
      epsilon: with a policy, each action is a uniform random one with this probability
        (refinement rounds' exploration).
      num_envs: sub-environments stepped together, or with uniform starts the interactions
        drawn together (the data depend on it).
      episode_steps: a time limit of this many steps instead of the task's (``1``: every
        interaction starts from a reset state); a truncation is not terminal. Not with uniform
        starts.
      sensor: None: state percepts (the observation); a :class:`FrameSensor`: pixel percepts,
        the words of the frames rendered before and after each step (``env`` must render
        ``rgb_array``: an id is made so). Not with uniform starts.
      starts: ``"reset"``: the interactions follow episodes from the task's reset states;
        ``"uniform"``: each is one step from a state drawn uniformly from the task's state
        box, set on the unwrapped environment (one of :data:`UNIFORM_STARTS`; the module
        docstring).

    Returns:
      :class:`rljc_jax.Transitions` (shapes in the module docstring).
    """
    task = _task(env, episode_steps, render=sensor is not None)
    n = _check_count("n", n, task.label)
    m = _check_count("num_envs", num_envs, task.label)
    if not 0.0 <= float(epsilon) <= 1.0:
        raise ValueError(
            f"Gymnasium environment {task.label!r}: epsilon must lie in [0, 1], got {epsilon}"
        )
    if starts not in ("reset", "uniform"):
        raise ValueError(
            f"Gymnasium environment {task.label!r}: starts must be 'reset' or 'uniform', "
            f"got {starts!r}"
        )
    if starts == "uniform" and (sensor is not None or episode_steps is not None):
        given = "sensor" if sensor is not None else "episode_steps"
        raise ValueError(
            f"Gymnasium environment {task.label!r}: starts='uniform' takes no {given} "
            "(each interaction is one step from a drawn state, seen as its observation)"
        )
    act = None if policy is None else _policy(policy, sensor is not None)
    view, pair = _views(sensor)
    parts: dict[str, list] = {k: [] for k in ("obs", "action", "reward", "next_obs", "done")}
    steps: Iterator[_Step]
    if starts == "uniform":
        made = task.make()
        close = made.close
        try:
            made.reset(seed=int(seed))
            box = _state_box(made.unwrapped, task.label)
        except BaseException:
            close()
            raise
        steps = _uniform_steps(made.unwrapped, box, task, seed, act, float(epsilon), m)
    else:
        vec = _vector(task, m)
        close = vec.close
        steps = _steps(vec, task, seed, act, float(epsilon), view, pair)
    count = 0
    try:
        for step in steps:
            rows = np.nonzero(step.real)[0][: n - count]
            before, after = (
                (step.obs, step.next_obs) if view is None else (step.seen, step.next_seen)
            )
            parts["obs"].append(before[rows])
            parts["action"].append(step.action[rows])
            parts["reward"].append(step.reward[rows])
            parts["next_obs"].append(after[rows])
            parts["done"].append(step.terminated[rows])
            count += rows.size
            if count >= n:
                break
    finally:
        close()

    def percepts(rows: list[np.ndarray]) -> Percepts:
        joined = np.concatenate(rows)
        return Percepts(real=joined) if sensor is None else Percepts(bits=joined)

    return Transitions(
        obs=percepts(parts["obs"]),
        action=np.concatenate(parts["action"]),
        reward=np.concatenate(parts["reward"]).astype(np.float32),
        next_obs=percepts(parts["next_obs"]),
        done=np.concatenate(parts["done"]),
    )


def evaluate(
    model: QModel | Policy,
    env: Any,
    episodes: int,
    seed: int,
    horizon: int | None = None,
    *,
    sensor: FrameSensor | None = None,
) -> dict:
    """The greedy policy of ``model`` scored over ``episodes`` episodes of ``env``.

    All episodes run at once in a vector of ``episodes`` sub-environments (reset seeds ``seed,
    seed + 1, ...``); the model's jitted ``policy_fn`` is called once per step for all of them,
    on the percepts it was fitted on (the observation, or with ``sensor`` the words of the
    rendered frames). Deterministic under ``seed``.

    Args:
      model: an :class:`rljc_jax.QModel` (or a callable, as ``collect``'s ``policy``).
      env: a Gymnasium id or ``gymnasium.Env``.
      episodes: episodes, >= 1.
      seed: the first reset seed.
      horizon: an episode's most steps (default: the task's time limit; one of the two must
        exist).
      sensor: the :class:`FrameSensor` of a model fitted on pixel percepts.

    Returns:
      ``{"return_mean", "return_std", "returns", "lengths", "success_rate", "episodes"}``:
      the undiscounted returns ``float[episodes]`` and their mean and (population) standard
      deviation, each episode's steps, and where the task reports ``info["is_success"]`` the
      fraction of episodes that ended with it true (else None).
    """
    task = _task(env, horizon, render=sensor is not None)
    m = _check_count("episodes", episodes, task.label)
    if task.time_limit is None:
        raise ValueError(
            f"Gymnasium environment {task.label!r} has no time limit: give evaluate a horizon"
        )
    act = _policy(model, sensor is not None)
    view, pair = _views(sensor)
    returns, lengths = np.zeros(m, np.float64), np.zeros(m, np.int64)
    running = np.ones(m, bool)
    success = np.full(m, np.nan)
    vec = _vector(task, m)
    try:
        for step in _steps(vec, task, seed, act, 0.0, view, pair):
            returns += np.where(running, step.reward, 0.0)
            lengths += running
            ended = running & (step.terminated | step.truncated)
            if "is_success" in step.info:
                flag = np.asarray(step.info["is_success"], bool)
                has = np.asarray(step.info.get("_is_success", np.ones(m, bool)), bool)
                success = np.where(ended & has, flag.astype(np.float64), success)
            running &= ~ended
            if not running.any():
                break
    finally:
        vec.close()
    seen = ~np.isnan(success)
    return {
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "returns": returns.tolist(),
        "lengths": lengths.tolist(),
        "success_rate": float(success[seen].mean()) if seen.any() else None,
        "episodes": m,
    }
