"""The ground of the maze: a 1280 x 1280 montage of 10 x 10 object pictures (paper section 4).

Conventions (shared by the whole ``vision`` package):

- A tapestry is ``uint8[1280, 1280, 3]`` in **BGR** channel order (OpenCV's), row 0 at the top.
- Tile ``t`` (``0 <= t < 100``) occupies rows ``128 * (t // 10) ...`` and columns
  ``128 * (t % 10) ...``; it shows object ``t + 1`` of COIL-100 when loaded from a real folder.
- Every object stands on black (value 0): the black backgrounds are the paper's "blank areas".

COIL-100 cannot be shipped, so :func:`make_tapestry` draws 100 objects procedurally and
deterministically from a seed: a body (ellipse, rounded box, polygon or bottle), a base colour with
Lambertian-like shading, a texture (stripes, checks, dots, marbling), and a few *motifs* drawn from
a bank shared by all objects (labels, rings, stars, small checker patches), pasted at the same scale
and orientation, so that the same local patterns recur between objects, as they do between the
cars, cups and boxes of COIL-100. The recurring motifs are why the visual vocabulary has fewer
distinct features than the tapestry has keypoints.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

__all__ = ["TILE", "GRID", "SIZE", "make_tapestry", "load_coil_montage", "montage"]

TILE = 128  # side of one object picture, pixels
GRID = 10  # tiles per side
SIZE = TILE * GRID  # 1280, side of the tapestry
N_MOTIFS = 24  # motifs in the shared bank
MOTIF = 44  # side of a motif patch, pixels
_WORDS = ("COIL", "RLJC", "JAX", "SIFT", "ULG", "100", "K9", "AB", "XR", "MAZE", "Q", "TEA")


def _motif_bank(rng: np.random.Generator) -> np.ndarray:
    """``uint8[N_MOTIFS, MOTIF, MOTIF, 3]`` small patterns, each on its own opaque plate."""
    bank = np.zeros((N_MOTIFS, MOTIF, MOTIF, 3), np.uint8)
    bank[:] = rng.integers(20, 120, (N_MOTIFS, 1, 1, 3)).astype(np.uint8)
    c = MOTIF // 2
    for i in range(N_MOTIFS):
        img = bank[i]
        colour = tuple(int(v) for v in rng.integers(80, 256, 3))
        other = tuple(int(v) for v in rng.integers(30, 200, 3))
        kind = i % 4
        if kind == 0:  # a two-line label
            w1, w2 = (_WORDS[int(j)] for j in rng.integers(len(_WORDS), size=2))
            cv2.rectangle(img, (2, 4), (MOTIF - 3, MOTIF - 5), other, -1)
            for row, word in ((c - 3, w1), (c + 11, w2)):
                cv2.putText(img, word[:3], (4, row), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1,
                            cv2.LINE_AA)  # fmt: skip
        elif kind == 1:  # concentric rings around a dot
            step = int(rng.integers(3, 5))
            for r in range(3, c - 1, step):
                cv2.circle(img, (c, c), r, colour if (r // step) % 2 else other, 1, cv2.LINE_AA)
            cv2.circle(img, (c, c), 2, colour, -1)
        elif kind == 2:  # a star with satellites
            n = int(rng.integers(4, 8))
            ang = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False) + rng.uniform(0, np.pi)
            rad = np.where(np.arange(2 * n) % 2 == 0, c - 6, (c - 6) * rng.uniform(0.3, 0.55))
            pts = np.stack([c + rad * np.cos(ang), c + rad * np.sin(ang)], 1).astype(np.int32)
            cv2.fillPoly(img, [pts], colour, cv2.LINE_AA)
            cv2.circle(img, (c, c), 3, other, -1)
            for x, y in rng.integers(3, MOTIF - 3, (5, 2)):
                cv2.circle(img, (int(x), int(y)), 2, other, -1, cv2.LINE_AA)
        else:  # a small checker patch
            q = int(rng.integers(3, 6))
            yy, xx = np.mgrid[0:MOTIF, 0:MOTIF]
            chk = ((yy // q + xx // (q + 1)) % 2).astype(bool)
            img[chk] = colour
            img[~chk] = other
    return bank


def _body_mask(rng: np.random.Generator) -> np.ndarray:
    """``uint8[TILE, TILE]`` (0/255) silhouette of one object, centred, inside a 14 px margin."""
    m = np.zeros((TILE, TILE), np.uint8)
    c = TILE // 2
    kind = int(rng.integers(4))
    if kind == 0:  # ellipse
        axes = (int(rng.integers(28, 50)), int(rng.integers(22, 50)))
        cv2.ellipse(m, (c, c), axes, float(rng.uniform(0, 180)), 0, 360, 255, -1, cv2.LINE_AA)
    elif kind == 1:  # rounded box
        w, h = int(rng.integers(30, 48)), int(rng.integers(26, 48))
        r = int(rng.integers(4, 14))
        cv2.rectangle(m, (c - w + r, c - h), (c + w - r, c + h), 255, -1)
        cv2.rectangle(m, (c - w, c - h + r), (c + w, c + h - r), 255, -1)
        for sx in (-1, 1):
            for sy in (-1, 1):
                cv2.circle(m, (c + sx * (w - r), c + sy * (h - r)), r, 255, -1, cv2.LINE_AA)
    elif kind == 2:  # polygon: convex hull of random points
        pts = rng.uniform(18, TILE - 18, (9, 2)).astype(np.int32)
        cv2.fillConvexPoly(m, cv2.convexHull(pts), 255, cv2.LINE_AA)
    else:  # bottle / cup: a body and a neck or handle
        w, h = int(rng.integers(20, 34)), int(rng.integers(30, 44))
        cv2.ellipse(m, (c, c + 10), (w, h - 10), 0, 0, 360, 255, -1, cv2.LINE_AA)
        nw = int(rng.integers(6, 12))
        cv2.rectangle(m, (c - nw, c - h), (c + nw, c), 255, -1)
        if rng.uniform() < 0.5:
            cv2.ellipse(m, (c + w, c + 8), (12, 16), 0, -90, 90, 255, 5, cv2.LINE_AA)
    return m


def _texture(rng: np.random.Generator) -> np.ndarray:
    """``float32[TILE, TILE]`` in [0, 1]: stripes, checks, dots or marbling."""
    yy, xx = np.mgrid[0:TILE, 0:TILE].astype(np.float32)
    kind = int(rng.integers(4))
    th = rng.uniform(0, np.pi)
    u = xx * np.cos(th) + yy * np.sin(th)
    v = -xx * np.sin(th) + yy * np.cos(th)
    if kind == 0:
        t = 0.5 + 0.5 * np.sin(u * 2 * np.pi / rng.uniform(9, 20))
        t = t * (0.5 + 0.5 * np.sin(v * 2 * np.pi / rng.uniform(14, 30)))
    elif kind == 1:
        q = rng.uniform(10, 20)
        t = ((np.floor(u / q) + np.floor(v / q)) % 2).astype(np.float32)
    elif kind == 2:
        t = np.zeros((TILE, TILE), np.float32)
        for x, y in rng.uniform(0, TILE, (int(rng.integers(14, 30)), 2)):
            cv2.circle(t, (int(x), int(y)), int(rng.integers(2, 6)), 1.0, -1, cv2.LINE_AA)
    else:
        noise = rng.uniform(0, 1, (TILE // 16, TILE // 16)).astype(np.float32)
        t = cv2.resize(noise, (TILE, TILE), interpolation=cv2.INTER_CUBIC)
        t = 0.5 + 0.5 * np.sin(6.0 * t + u / 12.0)
    return t.astype(np.float32)


def _object(rng: np.random.Generator, bank: np.ndarray) -> np.ndarray:
    """``uint8[TILE, TILE, 3]`` BGR picture of one object on black."""
    mask = _body_mask(rng)
    inside = mask > 0
    # Shading: a bump from the distance to the silhouette, lit from a random direction.
    dist = cv2.distanceTransform((mask > 127).astype(np.uint8), cv2.DIST_L2, 3)
    height = np.sqrt(np.clip(dist / max(float(dist.max()), 1.0), 0, 1))
    gy, gx = np.gradient(height)
    light = rng.uniform(-1, 1, 2)
    shade = np.clip(0.55 + 0.45 * height + 6.0 * (light[0] * gx + light[1] * gy), 0.15, 1.0)
    base = rng.uniform(60, 255, 3).astype(np.float32)
    accent = rng.uniform(20, 255, 3).astype(np.float32)
    tex = _texture(rng)[..., None]
    amount = rng.uniform(0.35, 0.8)
    colour = base * (1 - amount * tex) + accent * amount * tex
    img = colour * shade[..., None] * (mask[..., None] / 255.0)
    img = np.clip(img, 0, 255).astype(np.uint8)
    # Shared motifs: a MOTIF-px plate centred on a body pixel (same scale and orientation
    # everywhere); a plate near the silhouette may overhang onto the black margin, by at most
    # MOTIF / 2 px, which narrows the blank areas (DEFAULT_WINDOW in sensor.py allows for it).
    ys, xs = np.nonzero(inside)
    for _ in range(int(rng.integers(1, 4))):
        k = int(rng.integers(N_MOTIFS))
        j = int(rng.integers(len(ys)))
        y0 = int(np.clip(ys[j] - MOTIF // 2, 2, TILE - MOTIF - 2))
        x0 = int(np.clip(xs[j] - MOTIF // 2, 2, TILE - MOTIF - 2))
        img[y0 : y0 + MOTIF, x0 : x0 + MOTIF] = bank[k]
    return img


def montage(tiles: np.ndarray) -> np.ndarray:
    """``uint8[100, 128, 128, 3] -> uint8[1280, 1280, 3]``, tile ``t`` at cell ``divmod(t, 10)``."""
    tiles = np.asarray(tiles, np.uint8)
    if tiles.shape != (GRID * GRID, TILE, TILE, 3):
        raise ValueError(f"montage: expected tiles of shape (100, 128, 128, 3), got {tiles.shape}")
    return tiles.reshape(GRID, GRID, TILE, TILE, 3).transpose(0, 2, 1, 3, 4).reshape(SIZE, SIZE, 3)


def make_tapestry(seed: int = 0) -> np.ndarray:
    """Procedural COIL-like tapestry, ``uint8[1280, 1280, 3]`` BGR, deterministic in ``seed``."""
    bank = _motif_bank(np.random.default_rng([int(seed), 1_000_003]))
    tiles = np.stack([_object(np.random.default_rng([int(seed), t]), bank) for t in range(100)])
    return montage(tiles)


_COIL_NAME = re.compile(r"^obj(\d+)__(\d+)\.png$", re.IGNORECASE)


def load_coil_montage(folder, angle: int | None = None, require_all: bool = False) -> np.ndarray:
    """Montage of a real COIL-100 folder (files ``obj{i}__{angle}.png``, ``i`` in 1..100).

    Object ``i`` goes to tile ``i - 1``, resized to 128 x 128 (``INTER_AREA``). For each object the
    picture at ``angle`` is used, or, when ``angle`` is None, the one at angle 0 if present and else
    the smallest angle available. Objects with no picture stay black (a blank tile) unless
    ``require_all`` is set, which then raises.

    Returns:
        ``uint8[1280, 1280, 3]`` BGR.

    Raises:
        FileNotFoundError: the folder does not exist, holds no COIL picture, or (``require_all``)
            an object has no picture; the message names the folder or file.
        ValueError: a picture cannot be decoded; the message names the file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"load_coil_montage: no such folder: {folder}")
    found: dict[int, dict[int, Path]] = {}
    for p in folder.iterdir():
        m = _COIL_NAME.match(p.name)
        if m and 1 <= int(m.group(1)) <= GRID * GRID:
            found.setdefault(int(m.group(1)), {})[int(m.group(2))] = p
    if not found:
        raise FileNotFoundError(f"load_coil_montage: no obj{{i}}__{{angle}}.png files in {folder}")
    if angle is not None and not any(int(angle) in a for a in found.values()):
        have = sorted({a for angles in found.values() for a in angles})
        raise FileNotFoundError(
            f"load_coil_montage: no picture at angle {angle} in {folder} (angles found: {have})"
        )
    tiles = np.zeros((GRID * GRID, TILE, TILE, 3), np.uint8)
    for i in range(1, GRID * GRID + 1):
        angles = found.get(i, {})
        if angle is not None:
            path = angles.get(int(angle))
        else:
            path = angles.get(0, angles[min(angles)] if angles else None)
        if path is None:
            if require_all:
                want = f"obj{i}__{angle if angle is not None else 0}.png"
                raise FileNotFoundError(f"load_coil_montage: missing {folder / want}")
            continue
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None or img.size == 0:
            raise ValueError(f"load_coil_montage: cannot read image {path}")
        tiles[i - 1] = cv2.resize(img, (TILE, TILE), interpolation=cv2.INTER_AREA)
    return montage(tiles)
