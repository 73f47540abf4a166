"""rljc_jax.cache: the cache folder and JAX's persistent compilation cache."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rljc_jax.cache import NO_CACHE_ENV, cache_dir, memory_mappings, release_compiled

CHILD = """
import jax, jax.numpy as jnp
from rljc_jax.cache import enable_compilation_cache
hits = []
jax.monitoring.register_event_listener(
    lambda name, **kw: hits.append(name) if name == "/jax/compilation_cache/cache_hits" else None
)
print(enable_compilation_cache())
jax.jit(lambda x: jnp.sin(x) * 3 + 1)(jnp.arange(7.0)).block_until_ready()
print(len(hits))
"""


def _child(env):
    return subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True,
                          timeout=120, check=True).stdout.strip()  # fmt: skip


def test_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("RLJC_CACHE_DIR", str(tmp_path))
    assert cache_dir() == tmp_path
    monkeypatch.delenv("RLJC_CACHE_DIR")
    assert cache_dir().parts[-2:] == (".cache", "rljc_jax")


@pytest.mark.slow  # two fresh processes
def test_compilations_persist_across_processes(tmp_path):
    import os

    env = {k: v for k, v in os.environ.items() if k != NO_CACHE_ENV}
    env["RLJC_CACHE_DIR"] = str(tmp_path)
    assert _child(env).split() == [str(tmp_path / "xla"), "0"]  # compiled, written
    entries = sorted(p.name for p in (tmp_path / "xla").iterdir())
    assert entries, "a compilation was written"
    folder, hits = _child(env).split()  # the same program again: read from the cache
    assert int(hits) >= 1
    assert sorted(p.name for p in (tmp_path / "xla").iterdir()) == entries


def test_the_cache_can_be_switched_off(tmp_path):
    import os

    env = dict(os.environ, RLJC_CACHE_DIR=str(tmp_path), **{NO_CACHE_ENV: "1"})
    assert _child(env).split() == ["None", "0"]
    assert not (tmp_path / "xla").exists()


def test_release_compiled_frees_the_executables_memory_mappings():
    for bad in (-0.1, 1.5, True, "half"):
        with pytest.raises(ValueError, match="if_above must be a fraction"):
            release_compiled(if_above=bad)
    import jax
    import jax.numpy as jnp
    import numpy as np

    if memory_mappings() is None:
        return  # not Linux: nothing to count (the release itself is jax.clear_caches)
    f = jax.jit(lambda x: jnp.cos(x) * 2 - x.sum())
    before = memory_mappings()[0]
    for n in range(1, 61):  # 60 shapes: 60 executables, each with its JIT code mapped
        f(jnp.ones(n)).block_until_ready()
    grown = memory_mappings()[0]
    assert grown > before + 60
    assert release_compiled(if_above=1.0) is False  # under the cap: nothing dropped
    assert memory_mappings()[0] >= grown - 5
    assert release_compiled() is True
    assert memory_mappings()[0] < grown - 60  # the executables' mappings are gone
    np.testing.assert_allclose(f(jnp.ones(3)), np.cos(1.0) * 2 - 3, rtol=1e-6)  # recompiles
