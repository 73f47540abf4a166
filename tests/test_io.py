"""Files and word ids: what a user meets first (rljc_jax.io, the model files, the id checks)."""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile

import numpy as np
import pytest
from helpers import step_data

import rljc_jax as rj
from rljc_jax.io import ZIP_DATE_TIME, atomic_write, read_npz, write_json, write_npz

FOREST_CONF = rj.RLJCConfig(min_leaf_size=3, alpha=0.2, bonferroni=False, max_leaves=256)


def tiny_data(n=300, seed=0) -> rj.Transitions:
    """Words and two real components, one action component: a few joint classes."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    bits = rng.integers(-1, 20, (n, 5)).astype(np.int32)
    r = ((a[:, 0] < 0.4) + (bits == 3).any(1)).astype(np.float32)
    obs = rj.Percepts(bits=bits, real=rng.uniform(size=(n, 2)).astype(np.float32))
    return rj.Transitions(obs, a, r, obs, rng.uniform(size=n) < 0.5)


def discrete(data: rj.Transitions) -> rj.Transitions:
    return rj.Transitions(data.obs, (data.action[:, 0] > 0.5).astype(np.int32), data.reward,
                          data.next_obs, data.done)  # fmt: skip


def _one_line(e: BaseException, *names) -> str:
    """The message of a user-facing error: one line, naming ``names``, no chained cause."""
    msg = str(e)
    assert "\n" not in msg
    for name in names:
        assert str(name) in msg
    assert e.__cause__ is None and (e.__context__ is None or e.__suppress_context__)
    return msg


@pytest.fixture(scope="module")
def rljc_pair():
    d = tiny_data()
    return rj.fit(d, rj.RLJCConfig(seed=7), [0], [1]), rj.fit(d, rj.RLJCConfig(seed=7), [0], [1])


# --------------------------------------------------------------------------------- word ids
def _with_bits(data: rj.Transitions, bits: np.ndarray) -> rj.Transitions:
    obs = rj.Percepts(bits=bits, real=data.obs.real)
    return rj.Transitions(obs, data.action, data.reward, obs, data.done)


@pytest.mark.parametrize("bad", [2**31 - 1, 2**31, 2**32 - 1, 2**32, 2**40, -2, -(2**31) - 1])
def test_word_ids_outside_the_range_are_refused_not_wrapped(bad):
    d = tiny_data(40)
    bits = d.obs.bits.astype(np.int64)
    bits[3, 1] = bad
    for fit in (
        lambda x: rj.fit(x, None, [0], [1]),
        lambda x: rj.fit_forest(x, FOREST_CONF, 2, iterations=1),
        lambda x: rj.fit_rlvc(discrete(x), 2),
    ):
        with pytest.raises(ValueError, match=r"obs\.bits: ids must be") as e:
            fit(_with_bits(d, bits))
        msg = _one_line(e.value, bad)
        if bad > 0:
            assert f"-{bad}" not in msg  # 2**31 reported as itself, never as -2**31
    if bad == 2**31:
        assert "2147483648" in msg and "-2147483648" not in msg


def test_the_largest_word_id_and_the_padding_pass_any_integer_dtype():
    from rljc_jax.types import MAX_WORD_ID, validate_percepts

    assert MAX_WORD_ID == 2**31 - 2
    for dtype in (np.int64, np.uint64, np.int16, np.uint8):
        top = min(MAX_WORD_ID, np.iinfo(dtype).max)
        bits = np.array([[top, 0], [1, 2]], dtype)
        got = validate_percepts(rj.Percepts(bits=bits)).bits
        assert got.dtype == np.int32 and got.tolist() == [[top, 0], [1, 2]]
    got = validate_percepts(rj.Percepts(bits=np.array([[-1, 5]], np.int64))).bits
    assert got.tolist() == [[-1, 5]]


def test_a_query_with_wrapping_ids_is_refused(rljc_pair):
    model, _ = rljc_pair
    obs = tiny_data(4).obs
    bits = obs.bits.astype(np.int64)
    bits[0, 0] = 2**32 - 1  # would become the padding -1
    with pytest.raises(ValueError, match="4294967295") as e:
        model.value(rj.Percepts(bits=bits, real=obs.real))
    _one_line(e.value, "obs.bits")


def test_discrete_action_ids_past_int32_are_refused():
    d = discrete(tiny_data(40))
    action = d.action.astype(np.int64)
    action[0] = 2**32
    bad = rj.Transitions(d.obs, action, d.reward, d.next_obs, d.done)
    with pytest.raises(ValueError, match="4294967296 does not fit in int32") as e:
        rj.fit_rlvc(bad, 2)
    _one_line(e.value, "action")


# --------------------------------------------------------------------------------- file mode
@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_follow_the_umask(tmp_path, rljc_pair, umask, mode):
    old = os.umask(umask)
    try:
        write_json(tmp_path / "metrics.json", {"a": 1})
        write_npz(tmp_path / "arrays.npz", x=np.zeros(2))
        rljc_pair[0].save(tmp_path / "model.npz")
        rljc_pair[0].save(tmp_path / "model.npz")  # over an existing file: the same mode
    finally:
        os.umask(old)
    for name in ("metrics.json", "arrays.npz", "model.npz"):
        assert os.stat(tmp_path / name).st_mode & 0o777 == mode, name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arrays.npz", "metrics.json",
                                                          "model.npz"]  # fmt: skip


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "state.json"
    write_json(path, {"a": 1})
    with pytest.raises(RuntimeError):
        with atomic_write(path, "w") as f:
            f.write("half")
            raise RuntimeError("stop")
    assert json.loads(path.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]


# --------------------------------------------------------------------------------- load errors
def test_loading_what_is_not_a_model_says_so_in_one_line(tmp_path, rljc_pair):
    good = tmp_path / "good.npz"
    rljc_pair[0].save(good)
    raw = good.read_bytes()
    cases = {
        "random.npz": os.urandom(4096),
        "empty.npz": b"",
        "cut.npz": raw[: len(raw) // 2],
        "zip_head.npz": raw[:64],
    }
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
    np.save(tmp_path / "array.npy", np.zeros(3))
    for name in (*cases, "array.npy"):
        path = tmp_path / name
        with pytest.raises(ValueError) as e:
            rj.load(path)
        assert _one_line(e.value, path) == f"{path}: not a readable rljc_jax model file"
    with pytest.raises(ValueError) as e:
        rj.load(tmp_path / "random.npz")
    assert "pickle" not in str(e.value)

    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not an rljc_jax model file") as e:
        rj.load(tmp_path / "other.npz")
    _one_line(e.value, tmp_path / "other.npz")
    with zipfile.ZipFile(tmp_path / "text.npz", "w") as z:
        z.writestr("__meta__.npy", "not an array")
    with pytest.raises(ValueError, match="not a readable") as e:
        rj.load(tmp_path / "text.npz")
    _one_line(e.value, tmp_path / "text.npz")


def test_loading_a_missing_file_or_a_folder(tmp_path):
    for path in (tmp_path / "missing.npz", tmp_path / "no" / "such" / "model.npz"):
        with pytest.raises(FileNotFoundError) as e:
            rj.load(path)
        assert _one_line(e.value, path) == f"{path}: no such file"
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(FileNotFoundError) as e:
        rj.load(tmp_path / "file.txt" / "model.npz")
    _one_line(e.value, tmp_path / "file.txt" / "model.npz")
    with pytest.raises(IsADirectoryError) as e:
        rj.load(tmp_path)
    _one_line(e.value, tmp_path)
    with pytest.raises(IsADirectoryError):
        read_npz(tmp_path)


# --------------------------------------------------------------------------------- save errors
def test_saving_where_no_file_can_be_made_names_the_users_path(tmp_path, rljc_pair):
    model = rljc_pair[0]
    (tmp_path / "file.txt").write_text("x")
    for path in (tmp_path / "file.txt" / "model.npz", tmp_path / "file.txt" / "a" / "model.npz"):
        with pytest.raises(NotADirectoryError) as e:
            model.save(path)
        msg = _one_line(e.value, path)
        assert msg == f"cannot write {path}: {tmp_path / 'file.txt'} is not a folder"
        assert ".tmp" not in msg
    (tmp_path / "folder.npz").mkdir()
    with pytest.raises(IsADirectoryError) as e:
        model.save(tmp_path / "folder.npz")
    assert ".tmp" not in _one_line(e.value, tmp_path / "folder.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt", "folder.npz"]
    model.save(tmp_path / "new" / "deeper" / "model.npz")  # missing folders are made
    assert rj.load(tmp_path / "new" / "deeper" / "model.npz").n_leaves == model.n_leaves


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes anywhere")
def test_saving_into_a_read_only_folder_names_the_users_path(tmp_path, rljc_pair):
    folder = tmp_path / "locked"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        with pytest.raises(PermissionError) as e:
            rljc_pair[0].save(folder / "model.npz")
    finally:
        folder.chmod(0o700)
    assert ".tmp" not in _one_line(e.value, folder / "model.npz")


# --------------------------------------------------------------------------------- identical files
def _untimed(model) -> list[dict]:
    """The history's entries without their timings (NaN-equal under ``assert_equal``)."""
    return [{k: v for k, v in dataclasses.asdict(h).items() if "seconds" not in k}
            for h in model.history]  # fmt: skip


def _same_files(tmp_path, a, b):
    a.save(tmp_path / "a.npz")
    b.save(tmp_path / "b.npz")
    one, two = (tmp_path / "a.npz").read_bytes(), (tmp_path / "b.npz").read_bytes()
    assert one == two
    with zipfile.ZipFile(tmp_path / "a.npz") as z:
        assert {info.date_time for info in z.infolist()} == {ZIP_DATE_TIME}
    with np.load(tmp_path / "a.npz", allow_pickle=False) as z:  # a plain .npz
        meta = json.loads(str(z["__meta__"]))
    assert all("seconds" not in h and "stage_seconds" not in h for h in meta["history"])
    return rj.load(tmp_path / "a.npz")


def test_rljc_fits_of_one_seed_write_the_same_file(tmp_path, rljc_pair):
    a, b = rljc_pair
    assert a.n_leaves > 2 and a.history[0].seconds > 0  # the timings stay in memory
    back = _same_files(tmp_path, a, b)
    assert back.history == a.history  # timings are no part of a history's equality
    assert all(np.isnan(h.seconds) and h.stage_seconds == {} for h in back.history)
    back.save(tmp_path / "c.npz")  # a loaded model writes its file again, byte for byte
    assert (tmp_path / "c.npz").read_bytes() == (tmp_path / "a.npz").read_bytes()


def test_rlvc_fits_of_one_seed_write_the_same_file(tmp_path):
    d = discrete(tiny_data())
    a, b = rj.fit_rlvc(d, 2), rj.fit_rlvc(d, 2)
    back = _same_files(tmp_path, a, b)
    assert isinstance(back, rj.RLVCModel) and back.history == a.history
    np.testing.assert_array_equal(back.act(d.obs), a.act(d.obs))


def test_forest_fits_of_one_seed_write_the_same_file(tmp_path):
    data = step_data(n=200)
    a, b = (rj.fit_forest(data, FOREST_CONF, 2, iterations=2) for _ in range(2))
    assert a.history[0].seconds > 0
    back = _same_files(tmp_path, a, b)
    assert isinstance(back, rj.RLJCForest)
    np.testing.assert_equal(_untimed(back), _untimed(a))  # value_change is NaN at k = 0
    assert all(np.isnan(h.seconds) for h in back.history)
    np.testing.assert_array_equal(back.value(data.obs), a.value(data.obs))


def test_write_npz_is_a_function_of_the_arrays_alone(tmp_path):
    arrays = {"x": np.arange(5, dtype=np.int32), "y": np.array("text"), "z": np.eye(2)}
    write_npz(tmp_path / "a.npz", **arrays)
    write_npz(tmp_path / "b.npz", **arrays)
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    back = read_npz(tmp_path / "a.npz")
    assert sorted(back) == ["x", "y", "z"]
    for k, v in arrays.items():
        np.testing.assert_array_equal(back[k], v)
        assert back[k].dtype == v.dtype


# --------------------------------------------------------------------------------- old files
def _as_version_1(path, out, seconds):
    """``path`` rewritten as the format's version 1 was: ``np.savez``, timings in the history."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays.pop("__meta__")))
    meta["version"] = 1
    for h in meta["history"]:
        h["seconds"] = seconds
        if meta["format"] != "rljc_jax.RLJCForest":
            h["stage_seconds"] = {"step": seconds / 2}
    np.savez(out, __meta__=np.array(json.dumps(meta)), **arrays)


def test_files_of_version_1_with_timings_still_load(tmp_path, rljc_pair):
    d = tiny_data()
    rlvc = rj.fit_rlvc(discrete(d), 2)
    forest = rj.fit_forest(step_data(n=200), FOREST_CONF, 2, iterations=2)
    for name, model in (("rljc", rljc_pair[0]), ("rlvc", rlvc), ("forest", forest)):
        model.save(tmp_path / f"{name}.npz")
        _as_version_1(tmp_path / f"{name}.npz", tmp_path / f"{name}-v1.npz", 1.5)
        back = rj.load(tmp_path / f"{name}-v1.npz")
        assert type(back) is type(model)
        np.testing.assert_equal(_untimed(back), _untimed(model))
        assert all(h.seconds == 1.5 for h in back.history)
        np.testing.assert_array_equal(back.values, model.values)
        back.save(tmp_path / f"{name}-again.npz")  # written again in the current version
        again = (tmp_path / f"{name}-again.npz").read_bytes()
        assert again == (tmp_path / f"{name}.npz").read_bytes()
