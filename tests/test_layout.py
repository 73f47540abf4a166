"""The package's shape: no import circle, the engine apart from the oracles and the experiments,
and only ``rljc_jax`` installed."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "rljc_jax"
ENGINE = (
    "types", "tree", "words", "walks", "tree_growth", "fqi", "splits", "learner", "rljc", "rlvc",
    "models", "qmodel", "_prep", "io", "forest", "forest_fit", "forest_model", "word_store",
    "bagging",
)  # fmt: skip


def _imports() -> dict[str, set[str]]:
    """``module -> rljc_jax modules it imports`` (absolute and relative imports, any depth)."""
    mods = {}
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        mods[".".join(parts)] = (path, is_pkg)
    deps = {}
    for name, (path, is_pkg) in mods.items():
        package = name if is_pkg else name.rsplit(".", 1)[0]
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - node.level + 1]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                targets = [stem] + [f"{stem}.{a.name}" for a in node.names]
            # a module's own ancestor packages are not dependencies (Python runs them first)
            found |= {
                t for t in targets if t in mods and t != name and not name.startswith(t + ".")
            }
        deps[name] = found
    return deps


def test_no_module_imports_another_modules_private_name():
    """A name a module shares is public in its home module (``_prep``, the package's own
    database preparation, is a private module the package's modules share)."""
    found = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                private = [a.name for a in node.names if a.name.startswith("_")]
                private = [n for n in private if n != "_prep" and not n.startswith("__")]
                if private:
                    found.append(f"{path.relative_to(ROOT)}: {node.module} {private}")
    assert found == []


def test_no_module_imports_one_that_imports_it_back():
    deps = _imports()

    def reaches(a, b, seen=()):
        return any(d == b or (d not in seen and reaches(d, b, (*seen, d))) for d in deps[a])

    circles = sorted(m for m in deps if reaches(m, m))
    assert circles == []


def test_the_engine_imports_no_oracle_experiment_or_task():
    deps = _imports()
    for m in ENGINE:
        bad = {d for d in deps[f"rljc_jax.{m}"]
               if d.startswith(("rljc_jax.testing", "rljc_jax.experiments", "rljc_jax.envs",
                                "rljc_jax.vision", "rljc_jax.cli"))}  # fmt: skip
        assert not bad, (m, bad)


def test_only_rljc_jax_is_installed():
    project = (ROOT / "pyproject.toml").read_text()
    assert '\ninclude = ["rljc_jax*"]\n' in project
    assert '\nrljc = "rljc_jax.cli:main"\n' in project
    assert not (ROOT / "experiments" / "__init__.py").exists()  # scripts, not a package
    # every folder of the package is a regular package (find_packages skips the others)
    folders = [p for p in PACKAGE.rglob("*") if p.is_dir() and p.name != "__pycache__"]
    assert all((p / "__init__.py").exists() for p in folders), folders
