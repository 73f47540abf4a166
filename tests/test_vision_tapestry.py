"""Tapestry: shape, determinism, blank areas, montage layout and the COIL-100 loader."""

import cv2
import numpy as np
import pytest

from rljc_jax.vision import GRID, SIZE, TILE, load_coil_montage, make_tapestry, montage


def _tiles(t):
    return t.reshape(GRID, TILE, GRID, TILE, 3).transpose(0, 2, 1, 3, 4).reshape(-1, TILE, TILE, 3)


def test_shape_dtype_and_determinism():
    a, b, c = make_tapestry(0), make_tapestry(0), make_tapestry(1)
    assert a.shape == (SIZE, SIZE, 3) == (1280, 1280, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_objects_on_black():
    t = make_tapestry(0)
    tiles = _tiles(t)
    black = (t.max(axis=2) == 0).mean()
    assert 0.3 < black < 0.8, black  # blank areas, but objects too
    # Every tile holds an object and a black frame of 2 px (objects never touch each other).
    assert (tiles.reshape(100, -1).max(axis=1) > 50).all()
    frame = np.ones((TILE, TILE), bool)
    frame[2:-2, 2:-2] = False
    assert tiles[:, frame].max() == 0
    # The tiles are distinct pictures.
    flat = tiles.reshape(100, -1)
    assert len({row.tobytes() for row in flat}) == 100


def test_montage_layout():
    tiles = np.zeros((100, TILE, TILE, 3), np.uint8)
    tiles[37] = 200
    m = montage(tiles)
    assert m[3 * TILE : 4 * TILE, 7 * TILE : 8 * TILE].min() == 200
    assert m.sum() == 200 * TILE * TILE * 3
    with pytest.raises(ValueError, match="shape"):
        montage(tiles[:99])


def _write(path, colour, size=(64, 48)):
    img = np.zeros((size[1], size[0], 3), np.uint8)
    img[:] = colour
    assert cv2.imwrite(str(path), img)


def test_coil_loader(tmp_path):
    _write(tmp_path / "obj1__0.png", (0, 0, 255))
    _write(tmp_path / "obj1__5.png", (0, 255, 0))
    _write(tmp_path / "obj2__10.png", (255, 0, 0))
    _write(tmp_path / "obj2__5.png", (0, 255, 255))
    _write(tmp_path / "obj100__0.png", (9, 9, 9), size=(128, 128))
    (tmp_path / "readme.txt").write_text("not an image")
    m = load_coil_montage(tmp_path)
    tiles = _tiles(m)
    assert m.shape == (1280, 1280, 3) and m.dtype == np.uint8
    assert (tiles[0] == (0, 0, 255)).all()  # angle 0 preferred
    assert (tiles[1] == (0, 255, 255)).all()  # no angle 0: the smallest angle (5)
    assert (tiles[99] == 9).all()
    assert tiles[2:99].max() == 0  # missing objects are blank tiles
    tiles5 = _tiles(load_coil_montage(tmp_path, angle=5))
    assert (tiles5[0] == (0, 255, 0)).all() and tiles5[99].max() == 0


def test_coil_loader_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such folder"):
        load_coil_montage(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="no obj"):
        load_coil_montage(tmp_path)
    _write(tmp_path / "obj1__0.png", (1, 2, 3))
    with pytest.raises(FileNotFoundError, match="obj2__0.png"):
        load_coil_montage(tmp_path, require_all=True)
    with pytest.raises(FileNotFoundError, match=r"no picture at angle 45 .*angles found: \[0\]"):
        load_coil_montage(tmp_path, angle=45)
    (tmp_path / "obj3__0.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(ValueError, match="obj3__0.png"):
        load_coil_montage(tmp_path)
