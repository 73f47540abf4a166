"""What the benchmarks share: the best-of timer, the machine line, the BENCHMARKS.md entry and
the fresh child process a version is timed in."""

from __future__ import annotations

import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

BENCHMARKS = Path(__file__).resolve().parents[1] / "BENCHMARKS.md"


def best_of(fn, repeats: int = 3) -> float:
    """The fastest of ``repeats`` calls of ``fn`` (its result waited for), in seconds."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return min(times)


def machine_line() -> str:
    """The platform, devices, versions and the process's peak resident memory so far."""
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    return (
        f"Machine: {platform.platform()}, {len(jax.devices())} device(s), backend "
        f"{jax.default_backend()}; python {platform.python_version()}, jax {jax.__version__}, "
        f"numpy {np.__version__}; peak RSS {peak_gb:.2f} GB."
    )


def publish(name: str, body: str, append: bool = True) -> str:
    """Print the section ``## name (date)`` with ``body`` and append it to BENCHMARKS.md."""
    section = f"## {name} ({datetime.date.today()})\n\n{body}\n"
    print(section)
    if append:
        with BENCHMARKS.open("a") as f:
            f.write("\n" + section)
    return section


def run_child(code: str, argv, pythonpath: str | None, cwd: Path, label: str = "child") -> dict:
    """Run ``code`` in a fresh Python without the persistent compilation cache, on the package
    of ``pythonpath`` (a baseline worktree) or the installed checkout; its last stdout line,
    parsed as JSON."""
    env = dict(os.environ, RLJC_NO_COMPILE_CACHE="1")
    env.pop("PYTHONPATH", None)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    cmd = [sys.executable, "-c", code, *map(str, argv)]
    out = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=3600)
    if out.returncode:
        raise RuntimeError(f"{label} failed\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])
