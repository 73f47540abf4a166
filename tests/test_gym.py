"""Gymnasium tasks (``rljc_jax.envs.gym``, the ``gym`` extra): the adapter against Gymnasium
stepped by hand, truncation against termination, deterministic evaluation with a known
return, uniform starts against the unwrapped task stepped by hand, one-line refusals, pixel
percepts, a fit on Pendulum and ``rljc gym`` end to end."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import rljc_jax as rj

gym = pytest.importorskip("gymnasium", reason='the gym extra: pip install -e ".[gym]"')

from rljc_jax.envs import gym as rg  # noqa: E402


class Walk(gym.Env):
    """``x' = x + a`` on a line, ``a`` in ``[-1, 1]``, reward -1 a step; the episode
    terminates (``is_success`` where ``x' >= 1.5``) once ``|x'| >= 1.5``; ``x_0`` uniform in
    ``[-0.5, 0.5]``."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-5.0, 5.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.x = np.zeros(1, np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-0.5, 0.5, 1).astype(np.float32)
        return self.x.copy(), {}

    def step(self, action):
        self.x = (self.x + np.asarray(action, np.float32)).astype(np.float32)
        end = bool(abs(self.x[0]) >= 1.5)
        return self.x.copy(), -1.0, end, False, {"is_success": bool(self.x[0] >= 1.5)}


WALK_ID = "rljc-test/Walk-v0"
"""``Walk`` registered as an id: a Box task whose state ``collect`` cannot draw."""
if WALK_ID not in gym.registry:
    gym.register(WALK_ID, entry_point=Walk, max_episode_steps=20)


class Stub:
    """A QModel whose greedy policy is a given jittable ``(bits, real) -> actions``: the
    adapter calls only ``policy_fn`` and ``act``, so the protocol's other methods refuse."""

    def __init__(self, policy):
        self.policy = policy

    def q(self, obs, action):
        raise NotImplementedError

    def value(self, obs):
        raise NotImplementedError

    def act(self, obs):
        return np.asarray(self.policy(obs.bits, obs.real))

    def value_fn(self):
        raise NotImplementedError

    def policy_fn(self):
        return self.policy

    def save(self, path):
        raise NotImplementedError

    n_leaves = 1
    nbytes = 0


def _hand_collect(make, n, seed, num_envs):
    """``collect``'s rule stepped by hand on ``num_envs`` separate environments."""
    envs = [make() for _ in range(num_envs)]
    rng = np.random.default_rng(seed)
    low, high = envs[0].action_space.low, envs[0].action_space.high
    obs = [np.asarray(e.reset(seed=seed + i)[0], np.float32) for i, e in enumerate(envs)]
    resetting = [False] * num_envs
    rows = []
    while len(rows) < n:
        actions = rng.uniform(low, high, (num_envs, low.shape[0])).astype(np.float32)
        for i, e in enumerate(envs):
            if resetting[i]:  # the next-step autoreset: this step only resets
                obs[i], resetting[i] = np.asarray(e.reset()[0], np.float32), False
                continue
            nxt, r, term, trunc, _ = e.step(actions[i])
            rows.append((obs[i], actions[i], np.float32(r), np.asarray(nxt, np.float32), term))
            obs[i], resetting[i] = np.asarray(nxt, np.float32), term or trunc
    rows = rows[:n]
    return [np.stack([row[k] for row in rows]) for k in range(5)]


def test_collect_is_gymnasium_stepped_by_hand():
    data = rg.collect("Pendulum-v1", 250, seed=3, num_envs=2, episode_steps=60)
    hand = _hand_collect(lambda: gym.make("Pendulum-v1", max_episode_steps=60), 250, 3, 2)
    got = [data.obs.real, data.action, data.reward, data.next_obs.real, data.done]
    for a, b in zip(got, hand, strict=True):
        np.testing.assert_array_equal(a, b)
    assert data.obs.real.dtype == np.float32 and data.obs.real.shape == (250, 3)
    assert data.action.shape == (250, 1) and np.all(np.abs(data.action) <= 2.0)
    again = rg.collect("Pendulum-v1", 250, seed=3, num_envs=2, episode_steps=60)
    np.testing.assert_array_equal(again.obs.real, data.obs.real)
    other = rg.collect("Pendulum-v1", 250, seed=4, num_envs=2, episode_steps=60)
    assert not np.array_equal(other.obs.real, data.obs.real)


def test_truncation_is_not_terminal_and_next_obs_is_the_final_one():
    env = Walk()
    data = rg.collect(env, 400, seed=0, num_envs=3, episode_steps=3)
    obs, nxt, act = data.obs.real[:, 0], data.next_obs.real[:, 0], data.action[:, 0]
    np.testing.assert_allclose(nxt, obs + act, atol=1e-6)  # never a reset observation
    np.testing.assert_array_equal(data.done, np.abs(nxt) >= 1.5)  # termination only
    assert 0 < data.done.sum() < 400
    # the instance in one sub-environment: truncated episodes (3 steps, not terminal) occur
    one = rg.collect(env, 60, seed=0, num_envs=1, episode_steps=3)
    ends = ~np.isclose(one.next_obs.real[:-1, 0], one.obs.real[1:, 0])
    assert (ends & ~one.done[:-1]).any()
    np.testing.assert_array_equal(env.x, np.zeros(1, np.float32))  # the instance is not stepped


def test_collect_follows_a_policy_with_epsilon_greedy_exploration():
    push = Stub(lambda bits, real: jnp.ones((real.shape[0], 1), jnp.float32))
    greedy = rg.collect(Walk(), 50, seed=1, policy=push, num_envs=2)
    np.testing.assert_array_equal(greedy.action, np.ones((50, 1), np.float32))
    mixed = rg.collect(Walk(), 200, seed=1, policy=push, epsilon=0.5, num_envs=2)
    share = np.mean(mixed.action[:, 0] == 1.0)
    assert 0.3 < share < 0.7
    callable_policy = rg.collect(Walk(), 50, seed=1, policy=lambda obs: -np.ones((len(obs), 1)))
    np.testing.assert_array_equal(callable_policy.action, -np.ones((50, 1), np.float32))


def test_evaluate_is_deterministic_and_equals_a_hand_stepped_episode():
    damp = Stub(lambda bits, real: jnp.clip(-real[:, 2:3], -2.0, 2.0))
    scores = rg.evaluate(damp, "Pendulum-v1", episodes=3, seed=7, horizon=40)
    assert scores == rg.evaluate(damp, "Pendulum-v1", episodes=3, seed=7, horizon=40)
    assert scores["lengths"] == [40, 40, 40] and scores["success_rate"] is None
    for i in range(3):
        env = gym.make("Pendulum-v1")
        obs, total = env.reset(seed=7 + i)[0], 0.0
        for _ in range(40):
            action = np.clip(-np.asarray(obs, np.float32)[2:3], -2.0, 2.0)
            obs, r, *_ = env.step(action)
            total += r
        assert scores["returns"][i] == pytest.approx(total, rel=1e-12)
    assert scores["return_mean"] == pytest.approx(np.mean(scores["returns"]))
    assert scores["return_std"] == pytest.approx(np.std(scores["returns"]))


def test_evaluate_reports_success_where_the_task_defines_it():
    right = Stub(lambda bits, real: jnp.ones((real.shape[0], 1), jnp.float32))
    left = Stub(lambda bits, real: -jnp.ones((real.shape[0], 1), jnp.float32))
    good = rg.evaluate(right, Walk(), episodes=4, seed=0, horizon=10)
    assert good["success_rate"] == 1.0 and good["lengths"] == [2] * 4
    assert good["returns"] == [-2.0] * 4
    bad = rg.evaluate(left, Walk(), episodes=4, seed=0, horizon=10)
    assert bad["success_rate"] == 0.0


class DictObs(Walk):
    def __init__(self):
        super().__init__()
        self.observation_space = gym.spaces.Dict({"x": gym.spaces.Box(-5.0, 5.0, (1,))})


SENSOR = rg.FrameSensor(None, 32)  # type: ignore[arg-type]  # refused before it is used


@pytest.mark.parametrize(
    "call, words",
    [
        (lambda: rg.collect("CartPole-v1", 10, 0), ["'CartPole-v1'", "discrete", "RLVC"]),
        (lambda: rg.collect("NoSuchTask-v0", 10, 0), ["'NoSuchTask-v0'"]),
        (lambda: rg.collect(DictObs(), 10, 0), ["'DictObs'", "flat Box"]),
        (lambda: rg.collect("Pendulum-v1", 0, 0), ["'Pendulum-v1'", "n must be"]),
        (lambda: rg.evaluate(Stub(None), "Pendulum-v1", 0, 0), ["'Pendulum-v1'", "episodes"]),
        (lambda: rg.evaluate(Stub(None), Walk(), 2, 0), ["'Walk'", "horizon"]),
        (lambda: rg.collect(WALK_ID, 10, 0, starts="uniform"), [f"'{WALK_ID}'", "uniform"]),
        (lambda: rg.collect(Walk(), 10, 0, starts="uniform"), ["'Walk'", "Pendulum-v1"]),
        (
            lambda: rg.collect("Pendulum-v1", 10, 0, starts="random"),  # type: ignore[arg-type]
            ["starts", "'random'"],
        ),
        (
            lambda: rg.collect("Pendulum-v1", 10, 0, starts="uniform", episode_steps=5),
            ["'Pendulum-v1'", "episode_steps"],
        ),
        (
            lambda: rg.collect("Pendulum-v1", 10, 0, starts="uniform", sensor=SENSOR),
            ["'Pendulum-v1'", "sensor"],
        ),
    ],
)
def test_refusals_are_one_line_naming_the_task(call, words):
    with pytest.raises(ValueError) as info:
        call()
    message = str(info.value)
    assert "\n" not in message
    for w in words:
        assert w in message


# ------------------------------------------------------------------ uniform starts
def _state(task, obs):
    """The state a uniform start set, from its observation: ``float[m, 2]``."""
    if task == "Pendulum-v1":  # (cos theta, sin theta, theta-dot)
        return np.stack([np.arctan2(obs[:, 1], obs[:, 0]), obs[:, 2]], axis=1)
    return obs  # MountainCarContinuous-v0: the observation is the state


def _fields(data):
    return [data.obs.real, data.action, data.reward, data.next_obs.real, data.done]


STATE_BOXES = {
    "MountainCarContinuous-v0": ([-1.2, -0.07], [0.6, 0.07]),
    "Pendulum-v1": ([-np.pi, -8.0], [np.pi, 8.0]),
}


@pytest.mark.parametrize("task", list(STATE_BOXES))
def test_uniform_starts_cover_the_state_box_and_are_deterministic(task):
    data = rg.collect(task, 2000, seed=5, starts="uniform")
    low, high = (np.array(b) for b in STATE_BOXES[task])
    state = _state(task, data.obs.real)
    assert np.all(state >= low - 1e-6) and np.all(state <= high + 1e-6)
    for k in range(2):  # spread over the box: each tenth of each dimension holds 6-14 %
        counts = np.histogram(state[:, k], bins=10, range=(low[k], high[k]))[0]
        assert counts.min() > 120 and counts.max() < 280, counts
    top = rg.action_box(task)[1][0]
    assert data.action.shape == (2000, 1) and np.all(np.abs(data.action) <= top)
    again = rg.collect(task, 2000, seed=5, starts="uniform")
    for a, b in zip(_fields(again), _fields(data), strict=True):
        np.testing.assert_array_equal(a, b)
    start = rg.collect(task, 101, seed=5, starts="uniform")  # the start of the longer draw
    np.testing.assert_array_equal(start.obs.real, data.obs.real[:101])
    np.testing.assert_array_equal(start.action, data.action[:101])
    other = rg.collect(task, 2000, seed=6, starts="uniform")
    assert not np.array_equal(other.obs.real, data.obs.real)


@pytest.mark.parametrize("task", list(STATE_BOXES))
def test_uniform_starts_are_the_unwrapped_task_stepped_by_hand(task):
    n, m, seed = 45, 8, 2
    data = rg.collect(task, n, seed, num_envs=m, starts="uniform")
    env = gym.make(task)
    env.reset(seed=seed)
    u = env.unwrapped
    low, high = rg.action_box(task)
    box = np.array(STATE_BOXES[task], np.float32)
    rng = np.random.default_rng(seed)
    rows = []
    while len(rows) < n:  # the module docstring's draws, one block of m at a time
        states = rng.uniform(box[0], box[1], (m, 2)).astype(np.float32)
        actions = rng.uniform(low, high, (m, 1)).astype(np.float32)
        for state, action in zip(states, actions, strict=True):
            u.state = state.astype(np.float64)
            obs = u._get_obs() if task == "Pendulum-v1" else state
            nxt, r, term, trunc, _ = u.step(action)
            assert not trunc
            rows.append((obs, action, np.float32(r), np.asarray(nxt, np.float32), term))
    hand = [np.stack([row[k] for row in rows[:n]]) for k in range(5)]
    for a, b in zip(_fields(data), hand, strict=True):
        np.testing.assert_array_equal(a, b)
    env.close()


def test_uniform_starts_done_is_reaching_the_goal():
    data = rg.collect("MountainCarContinuous-v0", 3000, seed=0, starts="uniform")
    position, velocity = data.next_obs.real[:, 0], data.next_obs.real[:, 1]
    np.testing.assert_array_equal(data.done, (position >= 0.45) & (velocity >= 0.0))
    assert 0 < data.done.sum() < 3000  # the sparse reward is in the data
    bonus = 100.0 * data.done - 0.1 * data.action[:, 0] ** 2
    np.testing.assert_allclose(data.reward, bonus, rtol=1e-6)
    assert not rg.collect("Pendulum-v1", 200, seed=0, starts="uniform").done.any()


def test_uniform_starts_follow_a_policy_with_epsilon_greedy_exploration():
    def push(obs):
        return np.ones((len(obs), 1))

    greedy = rg.collect("MountainCarContinuous-v0", 40, 1, push, starts="uniform")
    np.testing.assert_array_equal(greedy.action, np.ones((40, 1), np.float32))
    mixed = rg.collect("MountainCarContinuous-v0", 400, 1, push, epsilon=0.5, starts="uniform")
    assert 0.35 < np.mean(mixed.action[:, 0] == 1.0) < 0.65
    random = rg.collect("MountainCarContinuous-v0", 8, 1, starts="uniform")
    np.testing.assert_array_equal(mixed.obs.real[:8], random.obs.real)  # a block's states
    explored = mixed.action[:8, 0] != 1.0  # ... and its random actions come first
    np.testing.assert_array_equal(mixed.action[:8][explored], random.action[explored])


def test_pixel_percepts_shapes_and_determinism():
    pytest.importorskip("pygame", reason="Pendulum-v1 renders with pygame")
    sensor = rg.pixel_sensor("Pendulum-v1", seed=0, frames=8, size=48, num_envs=2)
    assert sensor.vocab.size >= 1 and sensor.width == sensor.vocab.size
    data = rg.collect("Pendulum-v1", 6, seed=0, num_envs=2, sensor=sensor)
    assert data.obs.real is None and data.obs.bits.dtype == np.int32
    assert data.obs.bits.shape == data.next_obs.bits.shape == (6, sensor.width)
    bits = data.obs.bits
    assert bits.min() >= -1 and bits.max() < sensor.vocab.size and (bits[:, 0] >= 0).any()
    for row in bits:  # sorted unique ids, then padding
        ids = row[row >= 0]
        np.testing.assert_array_equal(ids, np.unique(ids))
        assert np.all(row[ids.size :] == -1)
    # one sub-environment: a step's next frame is the following step's frame
    one = rg.collect("Pendulum-v1", 3, seed=0, num_envs=1, sensor=sensor)
    np.testing.assert_array_equal(one.next_obs.bits[:-1], one.obs.bits[1:])
    again = rg.pixel_sensor("Pendulum-v1", seed=0, frames=8, size=48, num_envs=2)
    np.testing.assert_array_equal(again.vocab.descriptors, sensor.vocab.descriptors)
    np.testing.assert_array_equal(
        rg.collect("Pendulum-v1", 6, 0, num_envs=2, sensor=again).obs.bits, bits
    )
    seen = []

    def count_words(bits, real):
        seen.append(bits.shape)
        return jnp.clip((bits >= 0).sum(axis=1, keepdims=True) - 1.0, -2.0, 2.0)

    scores = rg.evaluate(Stub(count_words), "Pendulum-v1", 2, seed=0, horizon=3, sensor=sensor)
    assert scores == rg.evaluate(Stub(count_words), "Pendulum-v1", 2, 0, 3, sensor=sensor)
    assert scores["lengths"] == [3, 3] and seen[0] == (2, sensor.width)


def _tiny_forest(task: str, gamma: float):
    """300 random transitions of ``task``, its action box and a 2-tree, 2-iteration forest of
    the recipe for real percepts fitted on them."""
    data = rg.collect(task, 300, seed=0)
    low, high = rg.action_box(task)
    forest = rj.fit_forest(data, rj.FOREST_CONFIG.replace(gamma=gamma), 2, iterations=2,
                           cuts="random", self_loops="stay", action_low=low,
                           action_high=high)  # fmt: skip
    return data, low, high, forest


@pytest.mark.slow
def test_collect_then_fit_forest_gives_a_model_evaluate_scores():
    data, low, high, forest = _tiny_forest("Pendulum-v1", 0.95)
    assert isinstance(forest, rj.QModel)
    scores = rg.evaluate(forest, "Pendulum-v1", episodes=2, seed=0, horizon=10)
    assert scores["lengths"] == [10, 10] and np.isfinite(scores["return_mean"])
    assert scores == rg.evaluate(forest, "Pendulum-v1", episodes=2, seed=0, horizon=10)


TINY = (
    "--env Pendulum-v1 --learners rljc-forest fqi-extra-trees --sizes 200 --seeds 0 --episodes 2 "
    "--horizon 5 --forest-trees 2 --forest-iterations 2 --et-trees 3 --et-iterations 2"
).split()


@pytest.mark.slow
def test_rljc_gym_end_to_end_and_its_resume(tmp_path, monkeypatch, capsys):
    import json

    pytest.importorskip("sklearn", reason='fqi-extra-trees: pip install -e ".[baselines]"')
    from rljc_jax.cli import main
    from rljc_jax.experiments import gym as gym_command

    out = str(tmp_path / "run")
    assert main(["gym", *TINY, "--out", out]) == 0
    saved = json.loads((tmp_path / "run" / "results.json").read_text())
    rows = saved["runs"]
    assert [(r["learner"], r["n"], r["seed"]) for r in rows] == [
        ("rljc-forest", 200, 0),
        ("fqi-extra-trees", 200, 0),
    ]
    for r in rows:
        assert r["env"] == "Pendulum-v1" and np.isfinite(r["return_mean"]) and r["size"] > 0
        assert r["return_std"] >= 0 and r["fit_seconds"] >= 0 and len(r["returns"]) == 2
    assert (tmp_path / "run" / "return.png").stat().st_size > 0
    assert saved["settings"]["forest_trees"] == 2 and saved["settings"]["env"] == "Pendulum-v1"

    # a fresh run over it is refused; --resume fits only what is missing
    assert main(["gym", *TINY, "--out", out]) == 2
    assert "--resume" in capsys.readouterr().err
    fitted = []
    real_run_one = gym_command.run_one

    def counting(env, name, data, seed, settings, sensor=None):
        fitted.append((name, data.n, seed))
        return real_run_one(env, name, data, seed, settings, sensor)

    monkeypatch.setattr(gym_command, "run_one", counting)
    resumed = [
        "--env",
        "Pendulum-v1",
        "--learners",
        "rljc-forest",
        "--sizes",
        "200",
        "300",
        *TINY[7:],
    ]
    assert main(["gym", *resumed, "--out", out, "--resume"]) == 0
    assert fitted == [("rljc-forest", 300, 0)]
    rows = json.loads((tmp_path / "run" / "results.json").read_text())["runs"]
    assert len(rows) == 3 and rows[:2] == saved["runs"]
    # other settings are refused on resume, naming the flag
    assert main(["gym", *TINY, "--gamma", "0.9", "--out", out, "--resume"]) == 2
    assert "--gamma" in capsys.readouterr().err


def test_rljc_gym_refined_forest_collects_its_rounds_with_its_policy(monkeypatch):
    """``rljc-forest-refined``: the forest of the run's recipe on the first ``n // (R + 1)``
    random interactions, then each round the forest's epsilon-greedy interactions
    (``round_data``: ``rg.collect`` with the model, from its round's seed), ``n`` in all."""
    from rljc_jax.experiments import gym as G
    from rljc_jax.experiments import learners as L

    # leaves of 2, as _tiny_forest's: the fit of all 300 compiles once for both tests
    settings = {**G.DEFAULTS, "forest_trees": 2, "forest_iterations": 2, "rounds": 1,
                "forest_min_leaf": 2}  # fmt: skip
    data = rg.collect("Pendulum-v1", 300, seed=0)
    collected, fitted = [], []
    real_collect, real_forest = G.round_data("Pendulum-v1", 0, settings), L._forest

    def env(model, n, r):
        assert isinstance(model, rj.RLJCForest) and model.n_samples == fitted[-1]
        collected.append((n, r))
        got = real_collect(model, n, r)
        want = rg.collect("Pendulum-v1", n, G.round_seed(0, r), model, epsilon=0.2)
        np.testing.assert_array_equal(got.action, want.action)
        return got

    def forest(part, task, columns=None):
        fitted.append(part.n)
        return real_forest(part, task, columns)

    monkeypatch.setattr(L, "_forest", forest)
    low, high = rg.action_box("Pendulum-v1")
    task = L.Task(rj.RLJCConfig(gamma=0.95, seed=0), low.tolist(), high.tolist(), settings,
                  env=env, rounds=1)  # fmt: skip
    model = L.get("rljc-forest-refined", G.LEARNERS).fit(data, task)
    assert fitted == [150, 300] and collected == [(150, 1)]
    assert model.n_samples == 300
    assert G.round_seed(0, 1) != G.round_seed(0, 2) != G.round_seed(1, 1)


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--env", "CartPole-v1"], ["CartPole-v1", "RLVC"]),
        (["--env", "NoSuchTask-v0"], ["NoSuchTask-v0"]),
        (["--env", "Pendulum-v1", "--learners", "rlvc"], ["--learners"]),
        (["--env", "Pendulum-v1", "--sizes", "0"], ["--sizes"]),
        (["--env", "Pendulum-v1", "--rounds", "0"], ["--rounds"]),
        (["--env", "Pendulum-v1", "--round-epsilon", "1.5"], ["--round-epsilon"]),
        (["--env", WALK_ID, "--starts", "uniform"], [WALK_ID, "uniform"]),
        (["--env", "Pendulum-v1", "--starts", "random"], ["--starts", "random"]),
        (
            ["--env", "Pendulum-v1", "--starts", "uniform", "--episode-steps", "5"],
            ["--episode-steps", "--starts uniform"],
        ),
    ],
)
def test_rljc_gym_refusals_are_one_line(tmp_path, capsys, argv, words):
    from rljc_jax.cli import main

    assert main(["gym", *argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("rljc gym: error:")
    for w in words:
        assert w in err
    assert not (tmp_path / "x").exists()


def test_rljc_gym_uniform_starts_are_recorded_and_never_resumed_as_reset(tmp_path, capsys):
    import json

    pytest.importorskip("sklearn", reason='fqi-extra-trees: pip install -e ".[baselines]"')
    from rljc_jax.cli import main

    out = str(tmp_path / "car")
    tiny = "--env MountainCarContinuous-v0 --learners fqi-extra-trees --sizes 100 --seeds 0"
    tiny += " --episodes 1 --horizon 3 --et-trees 2 --et-iterations 1"
    assert main(["gym", *tiny.split(), "--starts", "uniform", "--out", out]) == 0
    saved = json.loads((tmp_path / "car" / "results.json").read_text())
    assert saved["settings"]["starts"] == "uniform"
    [row] = saved["runs"]
    assert row["starts"] == "uniform" and row["n"] == 100 and len(row["returns"]) == 1
    capsys.readouterr()
    assert main(["gym", *tiny.split(), "--out", out, "--resume"]) == 2  # reset starts
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--starts 'uniform' / 'reset'" in err


# --------------------------------------------------------------------------- MuJoCo tasks
MUJOCO = [("InvertedPendulum-v5", 4, 1), ("Reacher-v5", 10, 2)]
"""The MuJoCo tasks (the ``gym`` extra's mujoco): id, observation and action sizes."""


def _mujoco():
    pytest.importorskip("mujoco", reason='the MuJoCo tasks: pip install -e ".[gym]"')


@pytest.mark.parametrize("task, d, a", MUJOCO)
def test_mujoco_collect_is_gymnasium_stepped_by_hand(task, d, a):
    _mujoco()
    # InvertedPendulum's random episodes fall in a few steps; Reacher's are truncated at 50
    data = rg.collect(task, 160, seed=5, num_envs=2)
    hand = _hand_collect(lambda: gym.make(task), 160, 5, 2)
    got = [data.obs.real, data.action, data.reward, data.next_obs.real, data.done]
    for x, y in zip(got, hand, strict=True):
        np.testing.assert_array_equal(x, y)
    assert data.obs.real.dtype == np.float32 and data.obs.real.shape == (160, d)
    assert data.next_obs.real.shape == (160, d) and data.action.shape == (160, a)
    low, high = rg.action_box(task)
    assert low.shape == high.shape == (a,)
    assert np.all(data.action >= low) and np.all(data.action <= high)
    np.testing.assert_array_equal(rg.collect(task, 160, seed=5, num_envs=2).action, data.action)


def test_inverted_pendulum_termination_is_done_and_truncation_is_not():
    _mujoco()
    data = rg.collect("InvertedPendulum-v5", 400, seed=0, num_envs=1, episode_steps=5)
    obs, nxt = data.obs.real, data.next_obs.real
    # the task terminates once the pole leans past 0.2 rad; its reward is 1 while it stands
    np.testing.assert_array_equal(data.done, np.abs(nxt[:, 1]) > 0.2)
    np.testing.assert_array_equal(data.reward, (~data.done).astype(np.float32))
    ends = np.any(nxt[:-1] != obs[1:], axis=1)  # the next interaction starts a new episode
    np.testing.assert_array_equal(ends & data.done[:-1], data.done[:-1])
    truncated = ends & ~data.done[:-1]
    assert data.done.sum() > 10 and truncated.sum() > 10  # both kinds of episode end
    lengths = np.diff(np.nonzero(np.r_[True, ends])[0])
    assert lengths.max() <= 5  # the time limit of 5 steps


def test_inverted_pendulum_evaluate_ends_an_episode_at_its_fall():
    _mujoco()
    still = Stub(lambda bits, real: jnp.zeros((real.shape[0], 1), jnp.float32))
    scores = rg.evaluate(still, "InvertedPendulum-v5", episodes=3, seed=11)
    assert scores == rg.evaluate(still, "InvertedPendulum-v5", episodes=3, seed=11)
    for i in range(3):
        env = gym.make("InvertedPendulum-v5")
        env.reset(seed=11 + i)
        steps, total, terminated = 0, 0.0, False
        while not terminated:
            _, r, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
            steps, total = steps + 1, total + r
            assert not truncated
        assert scores["lengths"][i] == steps < 1000 and scores["returns"][i] == total


def test_reacher_two_component_action_reaches_the_model_and_the_task():
    _mujoco()
    seen = []

    def push(bits, real):  # outside the box [-1, 1]^2 in both components: clipped
        seen.append(real.shape)
        return jnp.tile(jnp.array([[3.0, -0.25]], jnp.float32), (real.shape[0], 1))

    scores = rg.evaluate(Stub(push), "Reacher-v5", episodes=2, seed=3, horizon=6)
    assert scores["lengths"] == [6, 6] and seen[0] == (2, 10)
    for i in range(2):
        env = gym.make("Reacher-v5")
        env.reset(seed=3 + i)
        total = 0.0
        for _ in range(6):
            _, r, _, _, info = env.step(np.array([1.0, -0.25], np.float32))
            assert info["reward_ctrl"] == pytest.approx(-(1.0 + 0.0625))
            total += r
        assert scores["returns"][i] == pytest.approx(total, rel=1e-12)
    # a model fitted on Reacher's data takes and gives both components, within the box
    data, low, high, forest = _tiny_forest("Reacher-v5", 0.9)
    np.testing.assert_array_equal(low, [-1.0, -1.0])
    np.testing.assert_array_equal(high, [1.0, 1.0])
    actions = np.asarray(forest.act(data.obs))
    assert actions.shape == (300, 2) and np.all(actions >= low) and np.all(actions <= high)
    assert np.unique(actions, axis=0).shape[0] > 1
    scores = rg.evaluate(forest, "Reacher-v5", episodes=2, seed=0, horizon=5)
    assert scores["lengths"] == [5, 5] and np.isfinite(scores["return_mean"])


@pytest.mark.slow
@pytest.mark.parametrize("task", ["InvertedPendulum-v5", "Reacher-v5"])
def test_rljc_gym_runs_the_mujoco_tasks(tmp_path, task):
    import json

    _mujoco()
    pytest.importorskip("sklearn", reason='fqi-extra-trees: pip install -e ".[baselines]"')
    from rljc_jax.cli import main

    out = tmp_path / "run"
    argv = ["gym", "--env", task, *TINY[2:], "--out", str(out)]
    assert main(argv) == 0
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert [r["learner"] for r in rows] == ["rljc-forest", "fqi-extra-trees"]
    for r in rows:
        assert r["env"] == task and np.isfinite(r["return_mean"]) and len(r["returns"]) == 2


def test_two_frame_percepts_show_the_frame_before():
    """``history=2``: a percept holds its frame's words and, as ids ``V..2V-1``, the words of
    the frame before it (an episode's first frame: its own), so the motion is seen."""
    pytest.importorskip("pygame", reason="Pendulum-v1 renders with pygame")
    one = rg.pixel_sensor("Pendulum-v1", seed=0, frames=8, size=48, num_envs=2)
    two = rg.pixel_sensor("Pendulum-v1", seed=0, frames=8, size=48, num_envs=2, history=2)
    np.testing.assert_array_equal(two.vocab.descriptors, one.vocab.descriptors)
    v = two.frame_width
    assert two.width == 2 * v == 2 * one.width
    single = rg.collect("Pendulum-v1", 5, seed=0, num_envs=1, sensor=one).obs.bits
    paired = rg.collect("Pendulum-v1", 5, seed=0, num_envs=1, sensor=two)
    bits = paired.obs.bits
    assert bits.shape == (5, 2 * v) and bits.max() < 2 * v

    def half(row, upper):
        ids = row[(row >= v) if upper else ((row >= 0) & (row < v))]
        return ids - v if upper else ids

    for t, row in enumerate(bits):
        ids = row[row >= 0]
        np.testing.assert_array_equal(ids, np.unique(ids))  # sorted, padding last
        assert np.all(row[ids.size :] == -1)
        np.testing.assert_array_equal(half(row, False), single[t][single[t] >= 0])
        before = single[max(t - 1, 0)]  # the reset frame is its own predecessor
        np.testing.assert_array_equal(half(row, True), before[before >= 0])
    np.testing.assert_array_equal(paired.next_obs.bits[:-1], bits[1:])
    with pytest.raises(ValueError, match="history must be 1 or 2"):
        rg.pixel_sensor("Pendulum-v1", seed=0, frames=8, size=48, history=3)
    # words in the cells of a grid: each is a feature at a place; merged, the plain words
    placed = rg.pixel_sensor("Pendulum-v1", seed=0, frames=8, size=48, num_envs=2, cells=2)
    assert placed.frame_width == 4 * one.frame_width == placed.width
    where = rg.collect("Pendulum-v1", 5, seed=0, num_envs=1, sensor=placed).obs.bits
    assert where.shape == (5, placed.width)
    for row, plain in zip(where, single, strict=True):
        np.testing.assert_array_equal(np.unique(row[row >= 0] // 4), plain[plain >= 0])
    with pytest.raises(ValueError, match="cells must be an int >= 1"):
        rg.pixel_sensor("Pendulum-v1", seed=0, frames=8, size=48, cells=0)


@pytest.mark.slow
def test_rljc_gym_on_pixel_percepts(tmp_path, capsys):
    """``--percepts pixels``: the RLJC learners fit the visual words of the rendered frames
    (each seed's own vocabulary; here two frames a percept), and are scored through the same
    sensor; the rows say so, a
    resume with state percepts is refused, and so are the baselines and uniform starts."""
    import json

    pytest.importorskip("pygame", reason="Pendulum-v1 renders with pygame")
    from rljc_jax.cli import main

    pixels = (
        "--env Pendulum-v1 --percepts pixels --frames 8 --frame-size 48 --sizes 120 "
        "--seeds 0 --episodes 2 --horizon 5 --forest-trees 2 --forest-iterations 2 "
        "--frame-history 2 --frame-cells 2"
    ).split()
    out = str(tmp_path / "pixels")
    learners = ["rljc-forest", "rljc"]
    assert main(["gym", *pixels, "--learners", *learners, "--out", out]) == 0
    assert "visual words" in capsys.readouterr().out
    saved = json.loads((tmp_path / "pixels" / "results.json").read_text())
    assert saved["settings"]["percepts"] == "pixels" and saved["settings"]["frame_size"] == 48
    assert saved["settings"]["frame_history"] == 2  # each percept: its frame and the one before
    assert saved["settings"]["frame_cells"] == 2
    assert [(r["learner"], r["percepts"], r["n"]) for r in saved["runs"]] == [
        ("rljc-forest", "pixels", 120),
        ("rljc", "pixels", 120),
    ]
    for r in saved["runs"]:
        assert np.isfinite(r["return_mean"]) and r["size"] >= 1 and len(r["returns"]) == 2
    # a resume with the same settings finds every run done (the rows record no frame history)
    assert main(["gym", *pixels, "--learners", *learners, "--out", out, "--resume"]) == 0
    assert "visual words" not in capsys.readouterr().out  # nothing collected, nothing fitted
    assert json.loads((tmp_path / "pixels" / "results.json").read_text()) == saved
    state = [a for a in pixels if a not in ("--percepts", "pixels")]
    assert main(["gym", *state, "--learners", "rljc-forest", "--out", out, "--resume"]) == 2
    assert "percepts" in capsys.readouterr().err
    refused = [
        (["--learners", "fqi-extra-trees"], "fqi-extra-trees take real percepts only"),
        (["--learners", "rljc", "--starts", "uniform"], "--starts reset"),
        (["--learners", "rljc", "--frame-size", "8"], "--frame-size"),
    ]
    for extra, message in refused:
        other = str(tmp_path / "other")
        assert main(["gym", *pixels, *extra, "--out", other]) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / "other" / "results.json").exists()
