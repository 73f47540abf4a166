"""Scale-out over processes (docs/design.md §8): a forest whose trees are split over two
``jax.distributed`` processes equals the one-process forest.

Two Python processes on this machine, one CPU device each, meet at a coordinator on a free
localhost port (``jax.distributed.initialize``; the CPU backend's collectives are Gloo's).
Each holds the whole database (replicated), builds ``Mesh(jax.devices(), ("trees",))`` over
both processes' devices and fits ``fit_forest(..., sharding=...)``: two trees a process, the
split rounds' counts and the max over the forest reduced across the processes, and the trees
gathered at the end, so each process saves the whole forest. The test fits the one-process
forest meanwhile and compares every array of the three saved models.

The database is ``test_sharding``'s ``exact`` kind: rewards in eighths, every interaction
terminal, so every float32 sum is exact whatever the order of its terms (which the devices'
reductions may change). The models are then equal bit for bit, values included. Its percepts
are real components only: visual words would add the word store's kernels to each of the
three fits' compilations (seconds of CPU) and nothing process-specific (the store's buffers are
per-tree arrays placed like the others).
"""

import os
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import rljc_jax as rj

pytestmark = pytest.mark.slow  # three forest fits at once, each compiling its kernels

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 240  # seconds for both processes; then both are killed

DATA = textwrap.dedent(
    """
    import numpy as np
    import rljc_jax as rj

    def database(n=256):
        rng = np.random.default_rng(0)
        obs, next_obs = (rj.Percepts(real=rng.uniform(0, 1, (n, 2)).astype(np.float32))
                         for _ in "ab")
        action = rng.uniform(0, 1, (n, 1)).astype(np.float32)
        reward = (2.0 * ((obs.real[:, 1] > 0.7) & (action[:, 0] < 0.5))
                  + 1.0 * (obs.real[:, 0] < 0.4) + rng.integers(-1, 2, n) / 8.0)
        return rj.Transitions(obs, action, reward.astype(np.float32), next_obs, np.ones(n, bool))

    CONFIG = rj.RLJCConfig(min_leaf_size=3, alpha=0.3, bonferroni=False, max_leaves=32)
    KW = dict(iterations=2, regrow_every=2, action_low=[0.0], action_high=[1.0])
    N_TREES = 4
    """
)

WORKER = DATA + textwrap.dedent(
    """
    import sys
    import jax

    process_id, port, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
    jax.distributed.initialize(coordinator_address=f"127.0.0.1:{port}", num_processes=2,
                               process_id=process_id)
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from rljc_jax import forest_fit

    assert jax.process_count() == 2 and len(jax.devices()) == 2, jax.devices()
    assert len(jax.local_devices()) == 1, jax.local_devices()
    sharding = NamedSharding(Mesh(np.array(jax.devices()), ("trees",)), PartitionSpec("trees"))
    grow, split = forest_fit._Grower.grow, []

    def spy(self, y, key=None):  # the growth's per-tree arrays span both processes
        split.append(not self.roots.kind.is_fully_addressable
                     and not y.is_fully_addressable and len(y.sharding.device_set) == 2)
        return grow(self, y, key)

    forest_fit._Grower.grow = spy
    forest = rj.fit_forest(database(), CONFIG, N_TREES, sharding=sharding, **KW)
    assert split and all(split), split
    forest.save(f"{out}/forest{process_id}.npz")
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env() -> dict:
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "").split()  # one CPU device a process
    env["XLA_FLAGS"] = " ".join(f for f in flags if "force_host_platform_device_count" not in f)
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    return env


def test_forest_split_over_two_processes_equals_the_one_process_forest(tmp_path):
    port, env = _free_port(), _env()
    args = [[sys.executable, "-c", WORKER, str(i), str(port), str(tmp_path)] for i in range(2)]
    pipes = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs = [subprocess.Popen(a, env=env, cwd=ROOT, **pipes) for a in args]
    try:
        scope: dict = {}
        exec(DATA, scope)  # the one-process forest, while the two processes fit theirs
        single = rj.fit_forest(scope["database"](), scope["CONFIG"], scope["N_TREES"],
                               **scope["KW"])  # fmt: skip
        single.save(tmp_path / "single.npz")
        deadline = time.monotonic() + TIMEOUT
        logs = [p.communicate(timeout=max(1.0, deadline - time.monotonic())) for p in procs]
    except subprocess.TimeoutExpired:
        for p in procs:
            p.kill()
        for p in procs:
            p.communicate()
        pytest.fail(f"the two jax.distributed processes did not finish in {TIMEOUT} s")
    finally:
        for p in procs:  # the one-process fit failed: no process is left behind
            if p.poll() is None:
                p.kill()
                p.communicate()
    for i, (p, (_, err)) in enumerate(zip(procs, logs, strict=True)):
        assert p.returncode == 0, f"process {i}:\n{err[-4000:]}"
    want = np.load(tmp_path / "single.npz")
    assert want["tree_leaves"].min() > 2, "the forest should grow its trees"
    for i in range(2):
        got = np.load(tmp_path / f"forest{i}.npz")
        assert sorted(got.files) == sorted(want.files)
        for k in want.files:  # every tree array, the values and the metadata
            np.testing.assert_array_equal(got[k], want[k], err_msg=f"process {i}: {k}")
