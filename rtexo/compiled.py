"""Which hot modules run compiled, and the guard that keeps a stale build from running.

setup.py compiles each module that has a ``.pxd`` beside its ``.py`` (Cython, from that same
source) and writes the SHA-256 of its sources beside the compiled file: its .py and .pxd, and those
of the modules whose types its .pxd cimports. A compiled module is imported only while its sources
still hash to that and the modules it cimports run compiled too; otherwise (the checkout was edited
since the build), or with RTEXO_INTERPRETED=1 in the environment, its .py is imported instead. The
two compute the same bits (tests/test_compiled.py), so this changes the speed, never the numbers."""
from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import os
import re
import sys
from pathlib import Path

_ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("rtexo", "sim_plant")
DIGEST_SUFFIX = ".source-sha256"             # setup.py writes it


_CIMPORT = re.compile(r"^\s*from\s+([\w.]+)\s+cimport\b|^\s*cimport\s+([\w., ]+)", re.M)


def env_flag(name: str) -> bool:
    """An on/off environment switch: unset, empty, 0, false or no is off."""
    return os.environ.get(name, "0").strip().lower() not in ("", "0", "false", "no")


def module_source(name: str, root: Path = _ROOT) -> Path:
    """The .py of module ``name`` in the tree at ``root``."""
    return root.joinpath(*name.split(".")).with_suffix(".py")


def cimports(name: str, root: Path = _ROOT) -> list[str]:
    """The project's modules whose compiled types the .pxd of ``name`` uses (``cimport``): the
    compiled module needs theirs compiled too."""
    try:
        text = module_source(name, root).with_suffix(".pxd").read_text()
    except (OSError, ValueError):
        return []
    mods = []
    for a, b in _CIMPORT.findall(text):
        mods += [a] if a else [m.split(" as ")[0].strip() for m in b.split(",")]
    return sorted({m for m in mods if m.partition(".")[0] in PACKAGES})


def source_digest(name: str, root: Path = _ROOT) -> str | None:
    """SHA-256 over the .py and .pxd of ``name`` and of every project module its .pxd cimports,
    transitively: what its compiled build was made from (setup.py writes it beside the build)."""
    h = hashlib.sha256()
    seen: set[str] = set()
    todo = [name]
    try:
        while todo:
            m = todo.pop(0)
            if m in seen:
                continue
            seen.add(m)
            py = module_source(m, root)
            for part in (py, py.with_suffix(".pxd")):
                h.update(part.read_bytes())
            todo += cimports(m, root)
    except OSError:
        return None
    return h.hexdigest()


def _built(py: Path) -> Path | None:
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        so = py.with_name(py.stem + suffix)
        if so.exists():
            return so
    return None


def orphan_builds(root: Path = _ROOT) -> list[Path]:
    """Compiled files in the packages whose module has no .pxd (any more): never imported."""
    out = set()
    for pkg in PACKAGES:
        for suffix in importlib.machinery.EXTENSION_SUFFIXES:
            for so in (root / pkg).rglob("*" + suffix):
                stem = so.name.partition(".")[0]          # a module's name has no dot
                if not so.with_name(stem + ".pxd").exists():
                    out.add(so)
    return sorted(out)


def hot_modules() -> list[str]:
    """The modules the build compiles: those with a .pxd beside their .py."""
    return sorted(".".join(p.relative_to(_ROOT).with_suffix("").parts)
                  for pkg in PACKAGES for p in (_ROOT / pkg).rglob("*.pxd") if p.with_suffix(".py").exists())


class _Guard(importlib.abc.MetaPathFinder):
    """For a module of the packages that has a compiled file beside it: None (the usual import,
    which takes the compiled file first) while that build is current, else the spec of its .py.
    A compiled file whose module has no .pxd is never current (an old build left behind)."""

    def __init__(self, interpreted: bool):
        self.interpreted = interpreted
        self.state: dict[str, str] = {}       # module -> "compiled", "interpreted", "stale", "not built"
        self._why: dict[str, str] = {}

    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] not in PACKAGES or "." not in name:
            return None
        py = self._source(name, path)
        if py is None or (_built(py) is None and not py.with_suffix(".pxd").exists()):
            return None                       # a plain module or package
        verdict = self.verdict(name, py)
        if verdict == "compiled" or verdict == "not built":
            return None                       # the usual import: the compiled file, or the only .py
        if verdict == "stale":
            print(f"rtexo: {name}: {self._why.get(name, 'its compiled build is stale')}; running the source "
                  "(rebuild: make setup, or pip install the checkout again)", file=sys.stderr)
        return importlib.util.spec_from_file_location(name, py)

    @staticmethod
    def _source(name: str, path) -> Path | None:
        """The .py of ``name`` where its package is (``path``: the package's __path__)."""
        leaf = name.rpartition(".")[2] + ".py"
        for folder in (path or ()):
            py = Path(folder) / leaf
            if py.exists():
                return py
        py = module_source(name)
        return py if py.exists() else None

    def verdict(self, name: str, py: Path | None = None, _seen: frozenset = frozenset()) -> str:
        """How ``name`` is to run: "compiled" only while its build is there, was made from its
        sources as they are, and every module it cimports runs compiled too (its types are theirs)."""
        v = self.state.get(name)
        if v is not None:
            return v
        py = py or module_source(name)
        root = py.parents[len(name.split(".")) - 1]
        so = _built(py)
        why = None
        if so is None:
            v = "not built"
        elif self.interpreted:
            v = "interpreted"
        elif not py.with_suffix(".pxd").exists():
            v, why = "stale", f"{so.name} is an old build (the module has no .pxd)"
        else:
            try:
                built_from = so.with_name(so.name + DIGEST_SUFFIX).read_text().strip()
            except (OSError, ValueError):
                built_from = None
            if built_from is None:
                v, why = "stale", f"{so.name} has no record of its sources (a build that did not finish)"
            elif built_from != source_digest(name, root):
                v, why = "stale", (f"its compiled build is older than its sources ({py.name}, {py.stem}.pxd or a "
                                   "module it cimports)")
            else:
                v = "compiled"
                for dep in cimports(name, root):
                    if dep not in _seen and self.verdict(dep, None, _seen | {name}) != "compiled":
                        v, why = "stale", f"it uses the compiled types of {dep}, which does not run compiled"
                        break
        self.state[name] = v
        if why:
            self._why[name] = why
        return v


_guard: _Guard | None = None


def install() -> None:
    """Put the guard first on sys.meta_path (rtexo/__init__.py calls this once)."""
    global _guard
    if _guard is None:
        _guard = _Guard(env_flag("RTEXO_INTERPRETED"))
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
