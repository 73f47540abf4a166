import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")

import jax  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# the same hypothesis examples on every run (CI must not fail on a draw that the last run did
# not make); HYPOTHESIS_PROFILE=explore draws new ones, to hunt for cases
settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

jax.config.update("jax_numpy_rank_promotion", "raise")

_CACHE = os.environ.get("RLJC_TEST_COMPILE_CACHE")
if _CACHE:  # reuse compiled kernels: make test-fast across runs, make test within one
    import atexit
    import shutil
    import tempfile

    from rljc_jax.cache import enable_compilation_cache

    if _CACHE == "fresh":  # a folder of this process's own, deleted at its exit (make test:
        # a module's kernels, dropped after it by _release_compiled_kernels, are read back
        # by the later modules of the same worker instead of compiled again)
        _CACHE = tempfile.mkdtemp(prefix="rljc-xla-tests-")
        atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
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


def pytest_collection_modifyitems(config, items):
    """The modules in ``SLOWEST_FIRST``'s order (a stable sort: each module's own tests keep
    theirs)."""
    rank = {name: i for i, name in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture(scope="session")
def shared_cache_dir(tmp_path_factory):
    """One ``RLJC_CACHE_DIR`` for the session's experiments, notebooks and ``rljc train``
    runs: the SIFT vocabulary is built once per worker, not once per test."""
    return tmp_path_factory.mktemp("rljc-cache")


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
