"""SIFT keypoints of the tapestry, the visual vocabulary (paper Eq. 11) and the real percept path.

Shapes (``P`` keypoints of the tapestry, ``V`` distinct visual features, ``J`` ids per keypoint):

- ``Vocabulary.descriptors: float32[V, 128]`` the SIFT descriptors of the distinct features;
  vocabulary id ``v`` is row ``v``.
- ``Vocabulary.keypoint_xy: float32[P, 2]`` keypoint ``(x, y)`` = (column, row) in tapestry pixels,
  OpenCV's convention (the centre of pixel ``(r, c)`` is ``(c, r)``).
- ``Vocabulary.keypoint_ids: int32[P, J]`` every vocabulary id within ``epsilon`` of the keypoint's
  descriptor, sorted ascending, ``-1`` = padding (``J`` = the largest count).

Distances are Euclidean between OpenCV SIFT descriptors (each has L2 norm ~512). The feature
detector of Eq. (11) is ``D(s, f) = exists f' in F(s): ||f - f'|| < epsilon`` (strict).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from rljc_jax.cache import cache_dir
from rljc_jax.io import write_npz
from rljc_jax.types import Percepts

__all__ = [
    "DEFAULT_EPSILON",
    "Vocabulary",
    "sift_features",
    "epsilon_pairs",
    "leader_clustering",
    "build_vocabulary",
    "match_descriptors",
    "percepts_from_images",
    "cache_dir",
]

DEFAULT_EPSILON = 200.0
"""Default epsilon of Eq. (11), in descriptor units (OpenCV SIFT descriptors have norm ~512).

Chosen from two distributions measured on ``make_tapestry(0)`` (docs/vision.md has the numbers):

- *re-observation*: the same tapestry keypoint seen again by SIFT run on a 192 px crop of the
  tapestry (the real path of the sensor). Its descriptor moves because the crop cuts the
  neighbourhood and the scale space: 75 % of the re-observed keypoints are within 4 of the
  original, 85 % within 56, 90 % within 117, 95 % within 223;
- *unrelated*: the nearest-neighbour distance between the 4,783 tapestry descriptors, bimodal:
  ~23 % near 0 (the recurring motifs, the same pattern twice) and a broad mode over 40..400
  (median ~140).

Epsilon = 200 (~0.4 of the descriptor norm) recognises ~94 % of the re-observed keypoints and
merges near-duplicates into one feature, giving 2,266 distinct features for 4,783 keypoints, a ratio
0.47 close to the paper's 2,467 / 5,520 = 0.45. Smaller epsilons make the real path miss its own
keypoints; larger ones merge unrelated patterns (at 230 the ratio falls to 0.40).
"""

_CHUNK = 1024  # rows of the pairwise distance matrix computed at once
_CACHE_VERSION = 1


@dataclass(frozen=True)
class Vocabulary:
    """Distinct visual features of a tapestry and, per keypoint, the features it exhibits."""

    descriptors: np.ndarray  # float32[V, 128]
    epsilon: float
    keypoint_xy: np.ndarray  # float32[P, 2], (col, row) pixels
    keypoint_ids: np.ndarray  # int32[P, J], sorted, -1 padded
    image_shape: tuple = (1280, 1280)  # (rows, cols) of the tapestry

    @property
    def size(self) -> int:
        """Number ``V`` of distinct visual features."""
        return int(self.descriptors.shape[0])

    @property
    def n_keypoints(self) -> int:
        return int(self.keypoint_xy.shape[0])


def _gray(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise TypeError(f"images must be uint8, got {image.dtype}")
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    raise ValueError(f"images must be HxW or HxWx3, got shape {image.shape}")


def sift_features(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV SIFT (default parameters) on one image.

    Returns:
        ``xy: float32[p, 2]`` keypoint (col, row) pixels and ``desc: float32[p, 128]``.
    """
    kps, desc = cv2.SIFT_create().detectAndCompute(  # type: ignore[attr-defined]
        _gray(image), None
    )
    if desc is None or not kps:
        return np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32)
    xy = np.array([k.pt for k in kps], np.float32)
    return xy, desc.astype(np.float32)


def _sq_norms(x: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", x, x, dtype=np.float64).astype(np.float32)


def _within(a: np.ndarray, b: np.ndarray, epsilon: float) -> tuple[np.ndarray, np.ndarray]:
    """All ``(i, j)`` with ``||a_i - b_j|| < epsilon``, in row chunks; ``int64[q]`` each."""
    bn = _sq_norms(b)
    rows, cols = [], []
    for start in range(0, a.shape[0], _CHUNK):
        blk = a[start : start + _CHUNK]
        d2 = _sq_norms(blk)[:, None] + bn[None, :] - 2.0 * (blk @ b.T)
        i, j = np.nonzero(d2 < np.float32(epsilon) ** 2)
        rows.append(i + start)
        cols.append(j)
    if not rows:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(rows), np.concatenate(cols)


def epsilon_pairs(desc: np.ndarray, epsilon: float) -> tuple[np.ndarray, np.ndarray]:
    """Edges of the epsilon-graph: ``(i, j)`` with ``i != j`` and ``||d_i - d_j|| < epsilon``."""
    i, j = _within(desc, desc, epsilon)
    keep = i != j
    return i[keep], j[keep]


def leader_clustering(n: int, edge_i: np.ndarray, edge_j: np.ndarray) -> np.ndarray:
    """Greedy leader clustering in keypoint order, computed in vectorized rounds.

    Sequential rule: keypoint ``i`` becomes a leader (a distinct feature) iff no earlier leader is
    within epsilon of it. Each round decides, all at once, every undecided keypoint whose earlier
    neighbours are all decided (it is covered if one is a leader, a leader otherwise); the first
    undecided keypoint is always decided, so the rounds end, and the result equals the sequential
    rule. The rounds are as many as the longest chain of dependencies (a handful).

    Args:
        n: number of keypoints.
        edge_i, edge_j: the epsilon-graph (both directions).

    Returns:
        ``bool[n]``: leader flags.
    """
    earlier = edge_j < edge_i
    ei, ej = edge_i[earlier], edge_j[earlier]  # ej is an earlier neighbour of ei
    state = np.zeros(n, np.int8)  # 0 undecided, 1 leader, 2 covered
    while (state == 0).any():
        by_leader = np.bincount(ei[state[ej] == 1], minlength=n) > 0
        waiting = np.bincount(ei[state[ej] == 0], minlength=n) > 0
        undecided = state == 0
        state[undecided & by_leader] = 2
        state[undecided & ~by_leader & ~waiting] = 1
    return state == 1


def _pad_rows(rows: np.ndarray, vals: np.ndarray, n: int) -> np.ndarray:
    """CSR-like ``(rows, vals)`` (any order) -> ``int32[n, J]`` sorted unique per row, -1 padded."""
    if rows.size == 0:
        return np.full((n, 1), -1, np.int32)
    pair = np.unique(rows.astype(np.int64) * (1 << 32) + vals.astype(np.int64))
    rows, vals = pair >> 32, pair & ((1 << 32) - 1)
    counts = np.bincount(rows, minlength=n)
    width = max(int(counts.max()), 1)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out = np.full((n, width), -1, np.int32)
    out[rows, np.arange(rows.size) - starts[rows]] = vals
    return out


def _vocabulary_from_features(
    xy: np.ndarray, desc: np.ndarray, epsilon: float, image_shape: tuple
) -> Vocabulary:
    n = desc.shape[0]
    ei, ej = epsilon_pairs(desc, epsilon)
    leader = leader_clustering(n, ei, ej)
    vocab_id = np.where(leader, np.cumsum(leader) - 1, -1)
    # Keypoint i carries its own id (if a leader) and the id of every leader within epsilon.
    own = np.nonzero(leader)[0]
    to_leader = leader[ej]
    rows = np.concatenate([own, ei[to_leader]])
    vals = np.concatenate([vocab_id[own], vocab_id[ej[to_leader]]])
    return Vocabulary(
        descriptors=desc[leader].astype(np.float32),
        epsilon=float(epsilon),
        keypoint_xy=xy.astype(np.float32),
        keypoint_ids=_pad_rows(rows, vals, n),
        image_shape=tuple(int(s) for s in image_shape[:2]),
    )


def _cache_key(tapestry: np.ndarray, epsilon: float) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(tapestry).tobytes())
    params = {"v": _CACHE_VERSION, "shape": list(tapestry.shape), "epsilon": float(epsilon),
              "opencv": cv2.__version__, "sift": "default"}  # fmt: skip
    h.update(json.dumps(params, sort_keys=True).encode())
    return h.hexdigest()[:32]


def _load_cached(path: Path, key: str) -> Vocabulary | None:
    """The vocabulary stored at ``path`` if it is readable and was built for ``key``, else None."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            vocab = Vocabulary(
                descriptors=z["descriptors"].astype(np.float32),
                epsilon=float(z["epsilon"]),
                keypoint_xy=z["keypoint_xy"].astype(np.float32),
                keypoint_ids=z["keypoint_ids"].astype(np.int32),
                image_shape=tuple(int(s) for s in z["image_shape"]),
            )
    except Exception:  # corrupt, truncated or foreign file: rebuild
        return None
    ok = (
        vocab.descriptors.ndim == 2
        and vocab.descriptors.shape[1] == 128
        and vocab.keypoint_xy.shape == (vocab.keypoint_ids.shape[0], 2)
        and vocab.keypoint_ids.max(initial=-1) < vocab.size
    )
    return vocab if ok else None


def build_vocabulary(
    tapestry: np.ndarray, epsilon: float | None = None, *, cache: bool | str | Path = True
) -> Vocabulary:
    """SIFT on the whole tapestry once, then the distinct visual features by the rule of Eq. (11).

    Args:
        tapestry: ``uint8[H, W, 3]`` BGR (or ``uint8[H, W]``).
        epsilon: threshold of Eq. (11); None = :data:`DEFAULT_EPSILON`.
        cache: True = the cache folder :func:`cache_dir`; a path = that folder; False = no cache.
            The file ``vocab_<key>.npz`` is keyed by a hash of the tapestry bytes, epsilon and the
            OpenCV version; a stale or unreadable file is rebuilt and overwritten.

    Returns:
        The :class:`Vocabulary`. Leaders are taken in OpenCV's keypoint order (deterministic).
    """
    tapestry = np.asarray(tapestry)
    epsilon = DEFAULT_EPSILON if epsilon is None else float(epsilon)
    if not epsilon > 0:
        raise ValueError(f"build_vocabulary: epsilon must be > 0, got {epsilon}")
    path = None
    if cache is not False:
        folder = cache_dir() if cache is True else Path(cache)
        key = _cache_key(tapestry, epsilon)
        path = folder / f"vocab_{key}.npz"
        if path.exists():
            vocab = _load_cached(path, key)
            if vocab is not None:
                return vocab
    xy, desc = sift_features(tapestry)
    if desc.shape[0] == 0:
        raise ValueError("build_vocabulary: SIFT found no keypoint in the tapestry")
    vocab = _vocabulary_from_features(xy, desc, epsilon, tapestry.shape)
    if path is not None:
        write_npz(path, key=key, descriptors=vocab.descriptors, epsilon=vocab.epsilon,
                  keypoint_xy=vocab.keypoint_xy, keypoint_ids=vocab.keypoint_ids,
                  image_shape=np.array(vocab.image_shape))  # fmt: skip
    return vocab


def match_descriptors(desc: np.ndarray, vocab: Vocabulary) -> np.ndarray:
    """Sorted unique ids ``int32[q]`` of the features within epsilon of any row of ``desc``."""
    if desc.shape[0] == 0:
        return np.zeros(0, np.int32)
    _, j = _within(desc.astype(np.float32), vocab.descriptors, vocab.epsilon)
    return np.unique(j).astype(np.int32)


def match_in_cells(xy: np.ndarray, desc: np.ndarray, vocab: Vocabulary, cells: int,
                   shape: tuple[int, ...]) -> np.ndarray:  # fmt: skip
    """Sorted unique ids ``int32[q]`` of the (feature, place) pairs an image shows: feature
    ``j`` within epsilon of a descriptor whose keypoint ``xy`` (col, row) lies in cell ``c``
    (row-major) of a ``cells`` x ``cells`` grid over an image of ``shape`` is word
    ``j * cells**2 + c``. SIFT's descriptors do not change as a part turns or moves (that is
    their point), so where the place of a feature is what matters (a pendulum's angle) the
    words must carry it."""
    if desc.shape[0] == 0:
        return np.zeros(0, np.int32)
    i, j = _within(desc.astype(np.float32), vocab.descriptors, vocab.epsilon)
    h, w = shape[:2]
    col = np.clip((xy[i, 0] * cells / w).astype(np.int64), 0, cells - 1)
    row = np.clip((xy[i, 1] * cells / h).astype(np.int64), 0, cells - 1)
    return np.unique(j * cells * cells + row * cells + col).astype(np.int32)


def percepts_from_images(images, vocab: Vocabulary, width: int | None = None,
                         cells: int = 1) -> Percepts:  # fmt: skip
    """The real path: SIFT on each image, descriptors matched to the vocabulary (Eq. 11).

    Args:
        images: a sequence of ``uint8[H, W, 3]`` BGR (or grey) images, any sizes.
        vocab: the vocabulary.
        width: the padded width ``k``; None = the largest id count (at least 1).
        cells: 1: the words are the vocabulary's features; more: a feature in each cell of a
            ``cells`` x ``cells`` grid over the image is a word of its own
            (:func:`match_in_cells`, ``vocab.size * cells**2`` words).

    Returns:
        ``Percepts(bits=int32[n, k])``: per image the sorted unique ids, ``-1`` padded.
    """
    if cells == 1:
        sets = [match_descriptors(sift_features(img)[1], vocab) for img in images]
    else:
        sets = [match_in_cells(*sift_features(img), vocab, cells, img.shape) for img in images]
    k = max([1] + [s.size for s in sets]) if width is None else int(width)
    if any(s.size > k for s in sets):
        raise ValueError(f"percepts_from_images: an image has more than width={k} features")
    bits = np.full((len(sets), k), -1, np.int32)
    for r, s in enumerate(sets):
        bits[r, : s.size] = s
    return Percepts(bits=bits)
