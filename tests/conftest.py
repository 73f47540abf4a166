import atexit
import os
import shutil
import tempfile
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
# the suite's kernels compiled without XLA's expensive optimization passes: its data are tiny, so
# compiling is most of its time (what the tests compare, results against the oracles and against
# each other, does not depend on them). The subprocesses of the end-to-end tests and the
# notebooks' kernels inherit it; a test marked ``optimized`` (its kernels' running costs more
# than their compiling) gets XLA's optimizations (pytest_runtest_setup below).
# RLJC_TEST_XLA_OPTIMIZE=1 keeps them for every test.
NO_OPT = os.environ.get("RLJC_TEST_XLA_OPTIMIZE") != "1"
if NO_OPT:
    os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

import jax  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# the same hypothesis examples on every run (CI must not fail on a draw that the last run did
# not make); HYPOTHESIS_PROFILE=explore draws new ones, to hunt for cases
settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

jax.config.update("jax_numpy_rank_promotion", "raise")

if "RLJC_CACHE_DIR" not in os.environ:  # the library's caches (vocabularies, fine references)
    # in a folder of this process's own, never the user's (the subprocesses inherit it)
    os.environ["RLJC_CACHE_DIR"] = tempfile.mkdtemp(prefix="rljc-cache-tests-")
    atexit.register(shutil.rmtree, os.environ["RLJC_CACHE_DIR"], ignore_errors=True)


def _atomic_compilation_cache_writes():
    """JAX's file cache (without its size bound, which needs ``filelock``) writes an entry in
    place, so a process reading it meanwhile may read half of it: each entry is written beside
    and renamed into place instead, so that the two workers can share one folder. Patches a
    private class of JAX's; where it is not there, the cache works as JAX wrote it."""
    try:
        from jax._src import lru_cache
    except ImportError:
        return
    cls = getattr(lru_cache, "LRUCache", None)
    suffix = getattr(lru_cache, "_CACHE_SUFFIX", None)
    if cls is None or suffix is None or getattr(cls, "_rljc_atomic", False):
        return
    put = cls.put

    def atomic_put(self, key: str, value: bytes) -> None:
        if getattr(self, "eviction_enabled", True):  # locked by JAX's own file lock
            return put(self, key, value)
        path = self.path / f"{key}{suffix}"
        if path.exists():
            return None
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_bytes(value)
        os.replace(tmp, path)
        return None

    cls.put, cls._rljc_atomic = atomic_put, True


_CACHE = os.environ.get("RLJC_TEST_COMPILE_CACHE")
if _CACHE:  # reuse compiled kernels: make test-fast across runs, make test within one
    from rljc_jax.cache import enable_compilation_cache

    if _CACHE == "fresh":  # a new folder, deleted at the exit of the process that made it
        # (make test: pytest's main process, before it starts the workers, which inherit the
        # path and share the folder: a kernel compiled by one is read by the other, and a
        # module's kernels, dropped after it by _release_compiled_kernels, are read back by
        # the later modules instead of compiled again)
        _CACHE = os.environ["RLJC_TEST_COMPILE_CACHE"] = tempfile.mkdtemp(prefix="rljc-xla-")
        atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
    _atomic_compilation_cache_writes()
    enable_compilation_cache(_CACHE)


# make test's two workers (--dist loadfile --no-loadscope-reorder) take whole modules in this
# order, each the next one when it runs low: the slowest first (seconds of a whole-suite run on
# a loaded 2-core machine, 1627 s in all), so that neither worker starts a long module while the
# other is about to finish; modules not listed (each under 20 s) follow in their file order
SLOWEST_FIRST = (
    "test_train.py",  # 306 s
    "test_notebooks.py",  # 180 s
    "test_forest.py",  # 161 s
    "test_scaling_actions.py",  # 134 s
    "test_learners.py",
    "test_data_scaling.py",
    "test_sharding.py",
    "test_distributed.py",
    "test_word_store.py",
    "test_maze.py",
    "test_screen.py",
    "test_splits.py",
    "test_ground_truth.py",
    "test_known_answers.py",
    "test_vision_sensor.py",
    "test_qmodel.py",
    "test_bagging.py",
    "test_evaluate.py",
    "test_api.py",
    "test_rlvc.py",
    "test_hypercube.py",
    "test_tree.py",
    "test_compare.py",  # 22 s
)


def pytest_runtest_setup(item):
    """XLA's optimizations on for a test marked ``optimized``, off for the others (before any
    of the test's fixtures is set up: a module fixture's kernels compile under its first
    test's setting)."""
    if NO_OPT:
        optimized = item.get_closest_marker("optimized") is not None
        jax.config.update("jax_disable_most_optimizations", not optimized)


def pytest_collection_modifyitems(config, items):
    """The modules in ``SLOWEST_FIRST``'s order (a stable sort: each module's own tests keep
    theirs)."""
    rank = {name: i for i, name in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture(scope="session")
def shared_cache_dir():
    """The session's one ``RLJC_CACHE_DIR`` (set above, shared by both workers) for its
    experiments, notebooks and ``rljc train`` runs: the SIFT vocabulary and the fine
    references are made once, not once per test, and a subprocess's compiled kernels
    (``rljc train``'s cache, ``xla/`` in it) are read by the later ones."""
    return Path(os.environ["RLJC_CACHE_DIR"])


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_kernels():
    """Each module's compiled executables are dropped after it: one process of the whole suite
    otherwise holds them all, and their JIT code's memory mappings reached Linux's cap
    (vm.max_map_count, 65,530) in test_scaling_actions, where XLA's compiler segfaulted."""
    yield
    from rljc_jax.cache import release_compiled

    release_compiled()


@pytest.fixture(scope="session")
def tapestry():
    """The default procedural tapestry (shared by the vision tests)."""
    from rljc_jax.vision import make_tapestry

    return make_tapestry(0)


@pytest.fixture(scope="session")
def vocab(tapestry):
    """Its SIFT vocabulary, built once per session without the disk cache."""
    from rljc_jax.vision import build_vocabulary

    return build_vocabulary(tapestry, cache=False)
