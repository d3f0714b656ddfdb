"""Which hot modules run compiled, and the guard that keeps a stale build from running.

setup.py compiles each module that has a ``.pxd`` beside its ``.py`` (Cython, from that same
source) and writes the SHA-256 of the .py and .pxd beside the compiled file. A compiled module is
imported only while its sources still hash to that; otherwise (the checkout was edited since the
build), or with RTEXO_INTERPRETED=1 in the environment, its .py is imported instead. The two
compute the same bits (tests/test_compiled.py), so this changes the speed, never the numbers."""
from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys
from pathlib import Path

_ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("rtexo", "sim_plant")
DIGEST_SUFFIX = ".source-sha256"             # setup.py writes it


def _digest(py: Path) -> str | None:
    h = hashlib.sha256()
    try:
        for part in (py, py.with_suffix(".pxd")):
            h.update(part.read_bytes())
    except OSError:
        return None
    return h.hexdigest()


def _built(py: Path) -> Path | None:
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        so = py.with_name(py.stem + suffix)
        if so.exists():
            return so
    return None


def hot_modules() -> list[str]:
    """The modules the build compiles: those with a .pxd beside their .py."""
    return sorted(".".join(p.relative_to(_ROOT).with_suffix("").parts)
                  for pkg in PACKAGES for p in (_ROOT / pkg).rglob("*.pxd") if p.with_suffix(".py").exists())


class _Guard(importlib.abc.MetaPathFinder):
    """For a hot module: None (the usual import, which takes the compiled file first) while its
    build is current, else the spec of its .py."""

    def __init__(self, interpreted: bool):
        self.interpreted = interpreted
        self.state: dict[str, str] = {}       # module -> "compiled", "interpreted", "stale", "not built"

    def find_spec(self, name, path=None, target=None):
        if not name.startswith(PACKAGES) or name.partition(".")[0] not in PACKAGES:
            return None
        py = _ROOT.joinpath(*name.split(".")).with_suffix(".py")
        if not py.with_suffix(".pxd").exists():
            return None
        so = _built(py)
        if so is None:
            self.state[name] = "not built"
            return None
        if self.interpreted:
            self.state[name] = "interpreted"
            return importlib.util.spec_from_file_location(name, py)
        try:
            built_from = so.with_name(so.name + DIGEST_SUFFIX).read_text().strip()
        except OSError:
            built_from = None
        if built_from is not None and built_from == _digest(py):
            self.state[name] = "compiled"
            return None
        self.state[name] = "stale"
        print(f"rtexo: {name}: its compiled build is older than {py.name} (or {py.stem}.pxd); running the "
              "source (rebuild: make setup, or pip install the checkout again)", file=sys.stderr)
        return importlib.util.spec_from_file_location(name, py)


_guard: _Guard | None = None


def install() -> None:
    """Put the guard first on sys.meta_path (rtexo/__init__.py calls this once)."""
    global _guard
    if _guard is None:
        _guard = _Guard(bool(os.environ.get("RTEXO_INTERPRETED")))
        sys.meta_path.insert(0, _guard)


def status() -> dict[str, str]:
    """Every hot module -> how it runs in this process: "compiled", "interpreted"
    (RTEXO_INTERPRETED), "stale" (edited since the build: its source runs), "not built" (no
    compiled file, e.g. no C compiler at install: its source runs), or "not imported" (yet)."""
    state = _guard.state if _guard is not None else {}
    return {name: state.get(name, "not imported") for name in hot_modules()}


def summary() -> str:
    """One line for logs: "compiled 7 of 7 hot modules", and what runs otherwise."""
    st = {k: v for k, v in status().items() if v != "not imported"}
    if not st:
        return "no hot module imported"
    n = sum(1 for v in st.values() if v == "compiled")
    other = sorted({v for v in st.values() if v != "compiled"})
    return f"compiled {n} of {len(st)} hot modules" + (f" ({', '.join(other)} otherwise)" if other else "")
