"""Visual percepts: a COIL-like tapestry, SIFT, the visual vocabulary (Eq. 11) and a jitted sensor.

Typical use::

    tapestry = make_tapestry(seed=0)          # uint8[1280, 1280, 3] BGR
    vocab = build_vocabulary(tapestry)        # cached on disk
    sense = make_sensor(vocab)                # jitted: float32[m, 2] -> Percepts(bits=int32[m, K])
    obs = sense(positions)                    # positions in [0, 1]^2, y up

or in one call ``sense = default_sensor(seed=0)``.
"""

from .sensor import DEFAULT_WINDOW, crop_window, make_sensor, max_pairs_in_window, window_origin
from .sift import (
    DEFAULT_EPSILON,
    Vocabulary,
    build_vocabulary,
    cache_dir,
    match_descriptors,
    percepts_from_images,
    sift_features,
)
from .tapestry import GRID, SIZE, TILE, load_coil_montage, make_tapestry, montage

__all__ = [
    "DEFAULT_EPSILON",
    "DEFAULT_WINDOW",
    "GRID",
    "SIZE",
    "TILE",
    "Vocabulary",
    "build_vocabulary",
    "cache_dir",
    "crop_window",
    "default_sensor",
    "load_coil_montage",
    "make_sensor",
    "make_tapestry",
    "match_descriptors",
    "max_pairs_in_window",
    "montage",
    "percepts_from_images",
    "sift_features",
    "window_origin",
]


def default_sensor(seed: int = 0, window: int = DEFAULT_WINDOW, epsilon: float | None = None,
                   cache=True):  # fmt: skip
    """``make_sensor(build_vocabulary(make_tapestry(seed), epsilon, cache=cache), window)``.

    Returns the jitted ``sense``; ``sense.vocab`` and ``sense.tapestry`` are attached.
    """
    tapestry = make_tapestry(seed)
    vocab = build_vocabulary(tapestry, epsilon, cache=cache)
    sense = make_sensor(vocab, window)
    sense.vocab = vocab
    sense.tapestry = tapestry
    return sense
