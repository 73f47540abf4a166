"""Scale-out (docs/design.md §8): a fit with the database sharded over 2 devices equals the
single-device fit.

The fit runs in a subprocess with ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (the
flag must be set before JAX starts). Every database array is placed with
``NamedSharding(Mesh(devices, ('data',)), PartitionSpec('data'))``, split on the sample axis;
``fit`` keeps the placement of arrays given as ``jax.Array`` (``_prep.prepare``), so every
per-sample kernel runs partitioned and the per-leaf sums become cross-device reductions.

Two databases:

- ``exact``: rewards in eighths, every interaction terminal, so every float32 sum (counts, means,
  residuals, split statistics) is exact whatever the order of its terms. The sharded model
  equals the single-device one bit for bit: tree arrays and values.
- ``general``: Gaussian reward noise and bootstrapped values. XLA sums the two shards' partial
  sums in another order than the single-device reduction, so the values differ in the last
  float32 bits (about 5e-7 here). The tree is still identical (no split decision sits on a
  rounding-level tie for this seed) and the values agree to ``atol=1e-5``.

The forest (``fit_forest(..., sharding=...)``) is split on the tree axis instead: two trees per
device, the database replicated, on the ``exact`` kind of data (with noise, tiny leaves hold
ties between a word test and a threshold of the same partition, which the last float32 bit of
another fusion breaks differently). Its trees are equal bit for bit.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # an experiment, a notebook or a full fit per test

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent(
    """
    import json
    import jax
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    import rljc_jax as rj
    from rljc_jax import _prep
    from rljc_jax.walks import assign_leaves

    assert jax.device_count() == 2, jax.devices()
    mesh = Mesh(np.array(jax.devices()), ("data",))
    sharding = NamedSharding(mesh, PartitionSpec("data"))  # the sample axis
    config = rj.RLJCConfig(min_leaf_size=8, max_iterations=10)


    def database(exact, n=512, k=3, vocab=8):
        rng = np.random.default_rng(0)

        def percepts():
            bits = np.sort(rng.integers(-1, vocab, (n, k)), axis=1).astype(np.int32)
            bits[:, 1:][bits[:, 1:] == bits[:, :-1]] = -1
            real = np.round(rng.uniform(0, 1, (n, 1)), 2).astype(np.float32)
            return rj.Percepts(bits=bits, real=real)

        obs, next_obs = percepts(), percepts()
        action = np.round(rng.uniform(0, 1, (n, 1)), 2).astype(np.float32)
        word = (obs.bits == 2).any(axis=1)
        reward = 2.0 * (word & (action[:, 0] < 0.5)) + 1.0 * (obs.real[:, 0] < 0.4)
        if exact:  # eighths, all terminal: every float32 sum is exact in any order
            reward = reward + rng.integers(-1, 2, n) / 8.0
            done = np.ones(n, bool)
        else:
            reward = reward + rng.normal(0, 0.3, n)
            done = rng.uniform(size=n) < 0.3
        return rj.Transitions(obs, action, reward.astype(np.float32), next_obs, done)


    out = {}
    for case in ("exact", "general"):
        data = database(case == "exact")
        sharded = jax.tree.map(lambda x: jax.device_put(x, sharding), data)
        prep, _ = _prep.prepare(sharded)
        fields = (prep.bits, prep.real, prep.action, prep.reward, prep.done, prep.next_bits)
        root = rj.JointTree.root([0.0], [1.0]).as_arrays()
        leaf = assign_leaves(root, prep.bits, prep.real, prep.action)
        single = rj.fit(data, config, [0.0], [1.0])
        multi = rj.fit(sharded, config, [0.0], [1.0])
        out[case] = {
            "placed": all(len(x.sharding.device_set) == 2 for x in fields),
            "entries_split": not prep.entry_word.sharding.is_fully_replicated
            and len(prep.entry_word.sharding.device_set) == 2,
            "kernel_devices": len(leaf.sharding.device_set),
            "n_leaves": [single.n_leaves, multi.n_leaves],
            "iterations": [len(single.history), len(multi.history)],
            "tree_equal": {
                name: bool(np.array_equal(getattr(single.tree, name), getattr(multi.tree, name)))
                for name in rj.JointTree.ARRAY_FIELDS
            },
            "values": [single.values.tolist(), multi.values.tolist()],
        }
    print("RESULT " + json.dumps(out))
    """
)


def _run_on_two_devices(script: str) -> dict:
    """Run ``script`` with 2 forced host devices; the JSON after its ``RESULT`` line."""
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "")
    env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count=2".strip()
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    proc = subprocess.run(
        [sys.executable, "-c", script],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT ") :])


def test_sharded_fit_equals_single_device_fit():
    results = _run_on_two_devices(SCRIPT)
    for case, out in results.items():
        assert out["placed"], f"{case}: the prepared database is not sharded over 2 devices"
        assert out["entries_split"], f"{case}: the word entry lists are not split over 2 devices"
        assert out["kernel_devices"] == 2, f"{case}: the leaf assignment did not run partitioned"
        single, multi = out["n_leaves"]
        assert single > 2, f"{case}: the fit should grow a tree"
        assert single == multi, case
        assert out["iterations"][0] == out["iterations"][1], case
        assert all(out["tree_equal"].values()), (case, out["tree_equal"])
        v_single, v_multi = (np.asarray(v, np.float32) for v in out["values"])
        if case == "exact":
            np.testing.assert_array_equal(v_multi, v_single)
        else:  # float32 sums of the two shards in another order: last-bit differences
            np.testing.assert_allclose(v_multi, v_single, rtol=0, atol=1e-5)


FOREST_SCRIPT = textwrap.dedent(
    """
    import json
    import jax
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    import rljc_jax as rj
    from rljc_jax import forest_fit

    assert jax.device_count() == 2, jax.devices()
    sharding = NamedSharding(Mesh(np.array(jax.devices()), ("trees",)), PartitionSpec("trees"))
    rng = np.random.default_rng(0)
    n, k, vocab = 400, 3, 8

    def percepts():
        bits = np.sort(rng.integers(-1, vocab, (n, k)), axis=1).astype(np.int32)
        bits[:, 1:][bits[:, 1:] == bits[:, :-1]] = -1
        return rj.Percepts(bits=bits, real=rng.uniform(0, 1, (n, 1)).astype(np.float32))

    obs, next_obs = percepts(), percepts()
    action = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    # rewards in eighths, every interaction terminal: every float32 sum is exact in any order
    # (as the single tree's "exact" case), so a tie between two tests of one partition is
    # broken the same way whatever the devices
    reward = (2.0 * ((obs.bits == 2).any(axis=1) & (action[:, 0] < 0.5))
              + 1.0 * (obs.real[:, 0] < 0.4) + rng.integers(-1, 2, n) / 8.0).astype(np.float32)
    data = rj.Transitions(obs, action, reward, next_obs, np.ones(n, bool))
    config = rj.RLJCConfig(min_leaf_size=3, alpha=0.3, bonferroni=False, max_leaves=128)
    placed = []
    grow = forest_fit._Grower.grow

    def spy(self, y, key=None):  # the per-tree arrays of the growth: on both devices
        placed.append(len(self.roots.kind.sharding.device_set) == 2
                      and len(y.sharding.device_set) == 2 and not y.sharding.is_fully_replicated)
        return grow(self, y, key)

    forest_fit._Grower.grow = spy
    kw = dict(iterations=3, regrow_every=2, action_low=[0.0], action_high=[1.0])
    single = rj.fit_forest(data, config, 4, **kw)
    multi = rj.fit_forest(data, config, 4, sharding=sharding, **kw)
    # random cuts: drawn for all trees, then placed, so each device's trees get the same ones
    single_r = rj.fit_forest(data, config, 4, cuts="random", **kw)
    multi_r = rj.fit_forest(data, config, 4, cuts="random", sharding=sharding, **kw)
    growths = list(placed)  # of the four fits above
    # blocked moves (s' = s, reward 0, not terminal) valued as staying: every other
    # interaction terminal
    loop = np.arange(n) % 4 == 0
    blocked = rj.Percepts(bits=np.where(loop[:, None], obs.bits, next_obs.bits),
                          real=np.where(loop[:, None], obs.real, next_obs.real))
    looped = rj.Transitions(obs, action, np.where(loop, 0.0, reward).astype(np.float32),
                            blocked, ~loop)
    options = {}
    for loops in ("stay",):
        one, two = (rj.fit_forest(looped, config, 4, self_loops=loops, sharding=sh, **kw)
                    for sh in (None, sharding))
        options[loops] = {
            "arrays_equal": all(np.array_equal(one.arrays[k], two.arrays[k]) for k in one.arrays),
            "values": [one.values.tolist(), two.values.tolist()],
        }
    try:
        rj.fit_forest(data, config, 3, sharding=sharding, **kw)
        error = None
    except ValueError as e:
        error = str(e)
    out = {
        "placed": growths[len(growths) // 4: len(growths) // 2],
        "leaves": [single.tree_leaves.tolist(), multi.tree_leaves.tolist()],
        "arrays_equal": {k: bool(np.array_equal(single.arrays[k], multi.arrays[k]))
                         for k in single.arrays},
        "values": [single.values.tolist(), multi.values.tolist()],
        "random_equal": {k: bool(np.array_equal(single_r.arrays[k], multi_r.arrays[k]))
                         for k in single_r.arrays},
        "random_values": [single_r.values.tolist(), multi_r.values.tolist()],
        "error": error,
        "options": options,
    }
    print("RESULT " + json.dumps(out))
    """
)


def test_forest_sharded_over_trees_equals_the_one_device_forest():
    out = _run_on_two_devices(FOREST_SCRIPT)
    assert out["placed"] and all(out["placed"]), "the growth did not run with the trees split"
    single, multi = out["leaves"]
    assert single == multi and min(single) > 2
    assert all(out["arrays_equal"].values()), out["arrays_equal"]
    np.testing.assert_allclose(np.asarray(out["values"][1]), np.asarray(out["values"][0]),
                               rtol=0, atol=1e-5)  # fmt: skip
    assert out["error"] is not None and "multiple" in out["error"]
    assert all(out["random_equal"].values()), out["random_equal"]
    np.testing.assert_allclose(np.asarray(out["random_values"][1]),
                               np.asarray(out["random_values"][0]), rtol=0, atol=1e-5)  # fmt: skip
    for loops, got in out["options"].items():  # the self-loop option
        assert got["arrays_equal"], loops
        np.testing.assert_allclose(np.asarray(got["values"][1]), np.asarray(got["values"][0]),
                                   rtol=0, atol=1e-5)  # fmt: skip
