"""Public API: validation, determinism, persistence, resume and compilation guards."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_data

import rljc_jax
from rljc_jax import Percepts, RLJCConfig, Transitions, fit, fit_rlvc, load
from rljc_jax.tree import model_words
from rljc_jax.walks import assign_leaves
from rljc_jax.words import word_bitmap


def small_data(seed=0, n=300):
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    bits = rng.integers(-1, 20, (n, 5)).astype(np.int32)
    r = ((a[:, 0] < 0.4) + (bits == 3).any(1)).astype(np.float32)
    obs = Percepts(bits=bits, real=rng.uniform(size=(n, 2)).astype(np.float32))
    return Transitions(obs, a, r, obs, rng.uniform(size=n) < 0.5)


def test_public_api_is_explicit():
    for name in rljc_jax.__all__:
        assert hasattr(rljc_jax, name)
    assert {"fit", "fit_rlvc", "load", "Percepts", "Transitions", "RLJCConfig"} <= set(
        rljc_jax.__all__
    )


@pytest.mark.parametrize(
    "field,value,exc",
    [
        ("gamma", 1.0, ValueError),
        ("gamma", -0.1, ValueError),
        ("gamma", float("nan"), ValueError),
        ("alpha", 0.0, ValueError),
        ("tau", -1.0, ValueError),
        ("min_leaf_size", 0, ValueError),
        ("fqi_tol", 0.0, ValueError),
        ("max_leaves", 0, ValueError),
        ("gamma", "0.9", TypeError),
        ("min_leaf_size", 2.5, TypeError),
        ("bonferroni", 1, TypeError),
        ("action_alpha", 0.0, ValueError),
        ("action_alpha", 1.0, ValueError),
        ("action_alpha", "0.01", TypeError),
    ],
)
def test_config_is_validated(field, value, exc):
    with pytest.raises(exc, match=field):
        RLJCConfig(**{field: value})


def _with(data, **changes):
    return dataclasses.replace(data, **changes)


def test_bad_data_gets_a_clear_error():
    d = small_data()
    n = d.n
    with pytest.raises(ValueError, match="reward contains NaN"):
        fit(_with(d, reward=np.where(np.arange(n) == 5, np.nan, d.reward)), None, [0], [1])
    with pytest.raises(ValueError, match="action contains NaN or inf"):
        fit(_with(d, action=np.full((n, 1), np.inf, np.float32)), None, [0], [1])
    with pytest.raises(ValueError, match="obs.real contains NaN"):
        bad = d.obs.real.copy()
        bad[3, 1] = np.nan
        fit(_with(d, obs=Percepts(bits=d.obs.bits, real=bad)), None, [0], [1])
    with pytest.raises(ValueError, match="done has"):
        fit(_with(d, done=d.done[:-1]), None, [0], [1])
    with pytest.raises(ValueError, match="next_obs has"):
        fit(_with(d, next_obs=d.next_obs.take(np.arange(n - 1))), None, [0], [1])
    with pytest.raises(ValueError, match="outside"):
        fit(d, None, [0.0], [0.5])
    with pytest.raises(ValueError, match="action_low must have shape"):
        fit(d, None, [0.0, 0.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="empty"):
        e = d.obs.take(np.arange(0))
        fit(
            Transitions(
                e, np.zeros((0, 1), np.float32), np.zeros(0, np.float32), e, np.zeros(0, bool)
            ),
            None,
            [0],
            [1],
        )
    with pytest.raises(ValueError, match="ids must be >= -1"):
        fit(_with(d, obs=Percepts(bits=d.obs.bits - 5, real=d.obs.real)), None, [0], [1])
    with pytest.raises(TypeError, match="obs.bits must have an integer dtype"):
        fit(_with(d, obs=Percepts(bits=d.obs.bits.astype(np.float32))), None, [0], [1])
    with pytest.raises(ValueError, match="action must have rank 2"):
        fit(_with(d, action=d.action[:, 0]), None, [0], [1])
    with pytest.raises(TypeError, match="done must have dtype bool"):
        fit(_with(d, done=d.done.astype(np.int32)), None, [0], [1])
    with pytest.raises(ValueError, match="at least one of"):
        Percepts()
    with pytest.raises(TypeError, match="config must be an RLJCConfig"):
        fit(d, {"gamma": 0.9}, [0], [1])
    with pytest.raises(ValueError, match=r"action ids must lie in \[0, 2\)"):
        fit_rlvc(_with(d, action=np.full(n, 2, np.int32)), 2)


def test_queries_validate_their_input():
    model = fit(small_data(), None, [0], [1])
    with pytest.raises(ValueError, match="obs.real is missing"):
        model.value(Percepts(bits=np.zeros((2, 3), np.int32)))
    with pytest.raises(ValueError, match="action must have shape"):
        model.q(
            Percepts(bits=np.zeros((2, 3), np.int32), real=np.zeros((2, 2), np.float32)),
            np.zeros((2, 2)),
        )
    with pytest.raises(ValueError, match="obs.real has 3 components"):
        model.act(Percepts(bits=np.zeros((2, 3), np.int32), real=np.zeros((2, 3), np.float32)))


def test_jittable_queries_take_word_bitmaps_as_the_id_rows():
    """A closed loop feeds the models the sensor's word bitmaps (``sense.words``), as wide as
    the vocabulary, not the model's: the same answers as the id rows."""
    d = small_data()
    words = word_bitmap(jnp.asarray(d.obs.bits), 64)  # wider than the model's 20 words
    model = fit(d, None, [0], [1])
    for fn in (model.policy_fn(), model.value_fn()):
        want = np.asarray(jax.jit(fn)(jnp.asarray(d.obs.bits), jnp.asarray(d.obs.real)))
        got = np.asarray(jax.jit(fn)(words, jnp.asarray(d.obs.real)))
        np.testing.assert_array_equal(got, want)
    # the forests' queries make their words the same way (tree.model_words): as they are
    assert model_words(words, 20, model.tree.kind, model.tree.index) is words


def test_same_seed_and_data_give_a_bit_identical_model():
    d = small_data()
    m1, m2 = fit(d, RLJCConfig(seed=7), [0], [1]), fit(d, RLJCConfig(seed=7), [0], [1])
    assert m1.n_leaves > 2
    for k in m1.tree.ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(m1.tree, k), getattr(m2.tree, k))
    np.testing.assert_array_equal(m1.values, m2.values)


@pytest.mark.parametrize("seed", [0, 7, 2**31 - 1, 2**32 - 1, 2**32 + 5, -1])
def test_the_host_made_hash_key_and_weights_are_jax_randoms(seed):
    """``rljc.hash_key`` and ``fqi.hash_weights`` (NumPy, no compilation) give
    ``jax.random.key(seed)``'s data and the weights the fold would draw from it."""
    from rljc_jax.fqi import hash_weights
    from rljc_jax.rljc import hash_key

    want = jax.random.key(seed)
    got = hash_key(seed)
    np.testing.assert_array_equal(got, np.asarray(jax.random.key_data(want)))
    for m in (1, 8, 33):
        drawn = jax.random.bits(want, (2, m), jnp.uint32) | jnp.uint32(1)
        np.testing.assert_array_equal(hash_weights(got, m), np.asarray(drawn))


def test_save_load_round_trip_and_corruption(tmp_path):
    d = small_data()
    model = fit(d, None, [0], [1])
    path = tmp_path / "m.npz"
    model.save(path)
    back = load(path)
    assert back.n_leaves == model.n_leaves and back.config == model.config
    np.testing.assert_array_equal(back.values, model.values)
    np.testing.assert_array_equal(back.act(d.obs), model.act(d.obs))
    assert back.history == model.history
    raw = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="not a readable"):
        load(tmp_path / "cut.npz")
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not an rljc_jax model"):
        load(tmp_path / "foreign.npz")
    # flip one value inside the archive: the checksum catches it
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["values"] = arrays["values"] + 1
    np.savez(tmp_path / "tampered.npz", **arrays)
    with pytest.raises(ValueError, match="checksum"):
        load(tmp_path / "tampered.npz")
    with pytest.raises(FileNotFoundError):
        load(tmp_path / "missing.npz")
    rlvc = fit_rlvc(_with(d, action=(d.action[:, 0] > 0.5).astype(np.int32)), 2)
    rlvc.save(tmp_path / "v.npz")
    back = load(tmp_path / "v.npz")
    assert type(back).__name__ == "RLVCModel"
    np.testing.assert_array_equal(back.act(d.obs), rlvc.act(d.obs))


def test_resume_gives_the_same_model():
    d = small_data(1)
    full = fit(d, None, [0], [1])
    snapshots = []
    fit(d, RLJCConfig(), [0], [1], callback=snapshots.append)
    mid = snapshots[1]
    assert not mid.complete
    resumed = fit(d, None, [0], [1], resume=mid)
    np.testing.assert_array_equal(resumed.values, full.values)
    np.testing.assert_array_equal(resumed.tree.kind, full.tree.kind)
    assert len(resumed.history) == len(full.history)
    with pytest.raises(ValueError, match="complete"):
        fit(d, None, [0], [1], resume=full)


def test_kernels_do_not_retrace_at_the_same_capacity():
    from rljc_jax import tree as T

    rng = np.random.default_rng(0)
    t = T.JointTree.root([0, 0], [1, 1], capacity=64)
    d = random_data(rng)
    args = (
        jax.numpy.asarray(d.obs.bits),
        jax.numpy.asarray(d.obs.real),
        jax.numpy.asarray(d.action),
    )
    assign_leaves(t.as_arrays(), *args)
    before = assign_leaves._cache_size()
    t.split(0, T.ACTION, 1, 0.5)
    t.split(1, T.BIT, 3, 0.0)
    assign_leaves(t.as_arrays(), *args)
    assert assign_leaves._cache_size() == before  # same capacity: same executable
    for _ in range(40):  # grow past 32 leaves: capacity doubles, one more compilation
        t.split(t.n_leaves - 1, T.REAL, 0, 0.5)
    assert t.capacity == 128
    assign_leaves(t.as_arrays(), *args)
    assert assign_leaves._cache_size() == before + 1


def test_a_whole_fit_compiles_each_kernel_a_bounded_number_of_times():
    from rljc_jax import learner, rljc

    kernels = (learner._search, learner._refine_step, rljc._fold, rljc._solve)
    before = learner._search._cache_size()
    fit(small_data(2, n=400), None, [0], [1])
    sizes = [k._cache_size() for k in kernels]
    assert sizes[0] - before <= 1  # one split search program per fit (BIT passes on device)
    fit(small_data(3, n=400), None, [0], [1])  # same shapes: nothing new to compile
    assert [k._cache_size() for k in kernels] == sizes


def test_a_one_device_database_is_uncommitted_whatever_its_inputs():
    """A jitted kernel's cache key holds its inputs' commitment: committed and uncommitted
    arrays mixed in one fit compile every kernel of the loop twice (the bagged trees with
    blocked moves staying did), so a database on one device is uncommitted throughout."""
    from rljc_jax import _prep

    d = small_data()
    given = dataclasses.replace(d, reward=jax.device_put(d.reward, jax.devices()[0]))
    assert given.reward.committed
    prep, host = _prep.staying(*_prep.prepare(given), 0.9)
    arrays = [v for v in vars(prep).values() if isinstance(v, jax.Array)]
    assert len(arrays) > 5 and not any(a.committed for a in arrays)


def test_entry_lists_keep_their_length_within_a_fill_step():
    """Two databases of one shape whose fills differ but stay in the same sixteenth of
    ``n * k`` give entry lists of the same length: a fit on either compiles the same kernels."""
    from rljc_jax._prep import _entries
    from rljc_jax.words import PAD_KEY

    def rows(fill, more=0):  # 40 rows of 10 ids, ``fill`` present in each, one more in ``more``
        b = np.full((40, 10), PAD_KEY, np.int32)
        b[:, :fill] = np.arange(fill)[None]
        b[:more, fill] = 9
        return b

    lengths = [int(_entries(rows(6, more))[0].shape[0]) for more in (0, 4)]  # 240, 244 ids
    assert lengths == [250, 250]  # ten sixteenths of 400
    sample, word = _entries(rows(6))
    assert int((np.asarray(word) >= 0).sum()) == 240  # the real entries, then -1 padding
    assert np.all(np.asarray(word)[240:] == -1)
    assert int(_entries(rows(0))[0].shape[0]) == 25  # no word at all: one sixteenth of padding


def test_split_chunk_respects_the_accumulator_budget():
    from rljc_jax.splits import ACCUMULATOR_BUDGET, MAX_SPLIT_CHUNK, SPLIT_CHUNK
    from rljc_jax.splits import max_chunk as _max_chunk

    assert _max_chunk(2266) == MAX_SPLIT_CHUNK  # the maze's vocabulary
    for v in (10_000, 100_000):
        cap = _max_chunk(v)
        assert SPLIT_CHUNK <= cap < MAX_SPLIT_CHUNK and (cap + 1) * v <= ACCUMULATOR_BUDGET
    with pytest.raises(ValueError, match="too large"):
        _max_chunk(2**25)


def test_every_public_function_and_method_has_type_hints():
    """Every parameter and return of the public API (``rljc_jax`` and its baselines) is
    annotated (``make lint`` type-checks them)."""
    import inspect

    import rljc_jax.baselines as baselines

    def missing(f, qualname):
        sig = inspect.signature(f)
        out = [f"{qualname}({p})" for p, v in sig.parameters.items()
               if v.annotation is inspect.Parameter.empty and p not in ("self", "cls")]  # fmt: skip
        if sig.return_annotation is inspect.Signature.empty and f.__name__ != "__init__":
            out.append(f"{qualname} -> ?")
        return out

    found = []
    for mod in (rljc_jax, baselines):
        for name in mod.__all__:
            obj = getattr(mod, name)
            if inspect.isfunction(obj):
                found += missing(obj, name)
            elif inspect.isclass(obj) and obj.__module__.startswith("rljc_jax"):
                for m, f in vars(obj).items():
                    if not m.startswith("_") and inspect.isfunction(f):
                        found += missing(f, f"{name}.{m}")
    assert found == []
