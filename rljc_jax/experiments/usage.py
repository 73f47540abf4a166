"""The command line every ``rljc`` command shares: a parser whose errors are one line naming
the flag the user typed, checked number types, and the output folder's checks.

A command refuses bad input before it writes anything: :func:`check_out` tests ``--out``
without creating it, :func:`check_fresh` refuses a fresh run into a folder that holds another
run (its run files) unless ``--overwrite``, and only then :func:`make_out` creates the folder
(deleting the old run's files where ``--overwrite`` asked for it). :func:`command` runs a
command's body and turns its refusals into one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

from rljc_jax.io import check_writable

__all__ = [
    "UsageError",
    "Parser",
    "HelpFormatter",
    "integer",
    "seed",
    "number",
    "flagged",
    "check_out",
    "check_fresh",
    "make_out",
    "add_out_arguments",
    "command",
]

SEED_LIMIT = 2**32
"""Seeds lie in ``[0, 2**32)``: a JAX key wraps a negative seed, NumPy refuses it."""


class UsageError(ValueError):
    """A refused command line; the message names the flag (``--sizes must be >= 1, got 0``)."""


class HelpFormatter(argparse.HelpFormatter):
    """Each option's help ends with its default (lists as their items, ``None`` as none),
    unless the help already says what the default is."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default is argparse.SUPPRESS or not action.option_strings:
            return text
        if "default" in text or "required" in text:
            return text
        if action.required:
            return f"{text} (required)"
        return f"{text} (default: {_shown(action.default).replace('%', '%%')})"


def _shown(value) -> str:
    if value is None:
        return "none"
    if isinstance(value, (list, tuple)):
        return " ".join(str(v) for v in value)
    return str(value)


_FIELD = re.compile(r"\b(?:TrainConfig|RLJCConfig)\.(\w+)")
_ARGUMENT = re.compile(r"^argument ([^:\s]+): ")
_GOT = re.compile(r"^(--[\w-]+): (.*) \(got (.*)\)$")


def flagged(message: str) -> str:
    """``message`` on one line, naming flags where it names settings: argparse's
    ``argument --n: must be >= 1, got 0`` reads ``--n must be >= 1, got 0`` and
    ``RLJCConfig.max_leaves: must be >= 1 (got 0)`` reads ``--max-leaves must be >= 1, got 0``."""
    message = " ".join(str(message).split())
    message = _FIELD.sub(lambda m: "--" + m.group(1).replace("_", "-"), message)
    m = _ARGUMENT.match(message)
    if m:
        rest = message[m.end() :]
        message = f"{m.group(1)} {rest}" if rest.startswith("must") else f"{m.group(1)}: {rest}"
    m = _GOT.match(message)
    if m:
        message = f"{m.group(1)} {m.group(2)}, got {m.group(3)}"
    return message


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` with :class:`HelpFormatter` and a plain usage line
    (``PROG [options]``), whose errors raise :class:`UsageError` (one line, no usage block)
    for :func:`command` to print."""

    def __init__(self, prog: str, description: str, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        kwargs.setdefault("usage", "%(prog)s [options]")
        super().__init__(prog=prog, description=description, **kwargs)

    def error(self, message):
        raise UsageError(flagged(message))


def integer(low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    """An argparse type: an int in ``[low, high)`` (either bound optional)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        shown = "2**32" if high == SEED_LIMIT else high
        if low is not None and value < low:
            if high is None:
                raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
            raise argparse.ArgumentTypeError(f"must lie in [{low}, {shown}), got {value}")
        if high is not None and value >= high:
            if low is None:
                raise argparse.ArgumentTypeError(f"must be < {shown}, got {value}")
            raise argparse.ArgumentTypeError(f"must lie in [{low}, {shown}), got {value}")
        return value

    parse.__name__ = "int"
    return parse


seed = integer(0, SEED_LIMIT)
"""An argparse type: a seed, in ``[0, 2**32)``."""


def number(
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = True,
) -> Callable[[str], float]:
    """An argparse type: a finite float in ``[low, high)`` (``low_open``, ``high_open`` say
    which ends are excluded; either bound optional)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
        below = low is not None and (value <= low if low_open else value < low)
        above = high is not None and (value >= high if high_open else value > high)
        if below or above:
            if high is None:
                raise argparse.ArgumentTypeError(f"must be {'>' if low_open else '>='} {low:g}, "
                                                 f"got {value:g}")  # fmt: skip
            if low is None:
                raise argparse.ArgumentTypeError(f"must be {'<' if high_open else '<='} "
                                                 f"{high:g}, got {value:g}")  # fmt: skip
            interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
            raise argparse.ArgumentTypeError(f"must lie in {interval}, got {value:g}")
        return value

    parse.__name__ = "float"
    return parse


def check_out(folder, flag: str = "--out") -> Path:
    """``folder`` as a ``Path`` if a run can write there; else :class:`UsageError`. Creates
    nothing: the nearest existing folder on its path is tested with an unnamed file."""
    path = Path(folder)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{flag} {path} is a file, not a folder")
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise UsageError(f"{flag} {path}: {probe} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as e:
        raise UsageError(f"{flag} {path}: cannot write to {probe} "
                         f"({e.strerror or e})") from None  # fmt: skip
    return path


def check_fresh(folder: Path, files: Sequence[str], overwrite: bool, resumable: bool) -> None:
    """Refuse a fresh run into ``folder`` while it holds any of a run's ``files``, unless
    ``overwrite``."""
    present = [name for name in files if (Path(folder) / name).exists()]
    if present and not overwrite:
        shown = ", ".join(present[:3]) + (", ..." if len(present) > 3 else "")
        hint = "--resume to continue it or --overwrite" if resumable else "--overwrite"
        raise UsageError(f"--out {folder} holds another run ({shown}); pass {hint} to replace "
                         "it, or choose another --out")  # fmt: skip


def make_out(folder, files: Sequence[str] = (), overwrite: bool = False) -> Path:
    """Create the checked output folder; with ``overwrite``, delete the old run's ``files``."""
    folder = check_writable(folder)
    if overwrite:
        for name in files:
            (folder / name).unlink(missing_ok=True)
    return folder


def add_out_arguments(p: argparse.ArgumentParser, default: str, resume: str | None) -> None:
    """``--out``, ``--overwrite`` and (where ``resume`` says what it skips) ``--resume``."""
    p.add_argument("--out", default=default, help="output folder")
    if resume is not None:
        p.add_argument("--resume", action="store_true", help=resume)
    p.add_argument("--overwrite", action="store_true",
                   help="start a fresh run in an --out that holds another run, deleting its "
                        "files first (without it such a run is refused)")  # fmt: skip


def check_resume_overwrite(args) -> None:
    """``--resume`` and ``--overwrite`` exclude each other."""
    if getattr(args, "resume", False) and args.overwrite:
        raise UsageError("--resume continues the run in --out and --overwrite replaces it: "
                         "pass one of them")  # fmt: skip


def command(prog: str, body: Callable[[list[str] | None], int | None], argv) -> int:
    """Run ``body(argv)``; a refusal (:class:`UsageError`, or a ``ValueError``, ``OSError`` or
    ``ImportError`` from the run) is one line ``PROG: error: ...`` on stderr and status 2."""
    try:
        status = body(argv)
    except (ValueError, OSError, ImportError) as e:
        print(f"{prog}: error: {flagged(str(e))}", file=sys.stderr, flush=True)
        return 2
    return 0 if status is None else int(status)
