"""Benchmark of the vision package: build time, the jitted sensor, and the real SIFT path.

Prints a markdown table and appends it to BENCHMARKS.md (``--no-append`` to skip). The real path
(crop the window, SIFT, match to the vocabulary) is timed on a few hundred positions and
extrapolated linearly to the sensor's batch size; the table says so.

    .venv/bin/python benchmarks/bench_vision.py [--positions 20000] [--real 200]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import cv2
import jax
import numpy as np

from rljc_jax.vision import (
    build_vocabulary,
    crop_window,
    make_sensor,
    make_tapestry,
    percepts_from_images,
)
from rljc_jax.words import word_bitmap


def _best(fn, repeat=5):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--positions", type=int, default=20000)
    ap.add_argument("--real", type=int, default=200, help="positions timed on the real path")
    ap.add_argument("--no-append", action="store_true")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    tapestry = make_tapestry(0)
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        vocab = build_vocabulary(tapestry, cache=tmp)  # cold: SIFT + vocabulary
        t2 = time.perf_counter()
        t_cached = _best(lambda: build_vocabulary(tapestry, cache=tmp), 3)
    sense = make_sensor(vocab)
    pos = jax.random.uniform(jax.random.key(0), (args.positions, 2))
    t3 = time.perf_counter()
    jax.block_until_ready(sense(pos).bits)
    t_compile = time.perf_counter() - t3
    t_sense = _best(lambda: jax.block_until_ready(sense(pos).bits))
    # what a closed loop needs: the percepts as word bitmaps, from the rows or directly
    n_words = -(-vocab.size // 32)
    via_rows = jax.jit(lambda p: word_bitmap(sense(p).bits, n_words * 32))
    jax.block_until_ready(via_rows(pos))
    jax.block_until_ready(sense.words(pos))
    t_rows_words = _best(lambda: jax.block_until_ready(via_rows(pos)))
    t_words = _best(lambda: jax.block_until_ready(sense.words(pos)))
    rpos = np.random.default_rng(0).uniform(0, 1, (args.real, 2)).astype(np.float32)
    t4 = time.perf_counter()
    percepts_from_images(crop_window(tapestry, rpos, sense.window), vocab)
    t_real = time.perf_counter() - t4
    t_real_all = t_real * args.positions / args.real

    rows = [
        ("tapestry generation", f"{t1 - t0:.3f} s", ""),
        ("SIFT + vocabulary (cold)", f"{t2 - t1:.3f} s", f"{vocab.n_keypoints} keypoints"),
        ("tapestry + SIFT + vocabulary", f"{t2 - t0:.3f} s", "target < 5 s"),
        ("vocabulary from cache", f"{t_cached:.3f} s", f"{vocab.size} distinct features"),
        ("sense: compile + first call", f"{t_compile:.3f} s", f"K = {sense.k_max}"),
        (f"sense, {args.positions} positions", f"{t_sense:.3f} s", "target < 0.5 s, best of 5"),
        (
            f"sense + word_bitmap, {args.positions} positions",
            f"{t_rows_words:.3f} s",
            "bitmaps from the id rows, best of 5",
        ),
        (
            f"sense.words, {args.positions} positions",
            f"{t_words:.3f} s",
            f"the same bitmaps directly: {t_rows_words / t_words:.1f}x faster",
        ),
        (f"real path, {args.real} positions", f"{t_real:.3f} s", "crop + SIFT + match"),
        (
            f"real path, {args.positions} positions",
            f"{t_real_all:.1f} s",
            f"extrapolated from {args.real}",
        ),  # fmt: skip
        ("ratio real / sense", f"{t_real_all / t_sense:.0f} x", ""),
    ]
    machine = f"{platform.uname().system} {platform.uname().release} {platform.machine()}"
    lines = [
        f"## bench_vision ({datetime.date.today().isoformat()})",
        "",
        f"Machine: {machine}, {os.cpu_count()} CPUs, jax {jax.__version__} "
        f"({jax.default_backend()}), numpy {np.__version__}, opencv {cv2.__version__}, "
        f"python {platform.python_version()}. Window {sense.window} px, "
        f"epsilon {vocab.epsilon:g}.",
        "",
        "| step | time | note |",
        "|---|---|---|",
        *[f"| {a} | {b} | {c} |" for a, b, c in rows],
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_append:
        path = Path(__file__).resolve().parent.parent / "BENCHMARKS.md"
        if not path.exists():
            path.write_text("# Benchmarks\n\n")
        with path.open("a") as f:
            f.write("\n" + text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
