"""Build step for the compiled hot path (everything else is in pyproject.toml).

A module with a ``.pxd`` file beside its ``.py`` is compiled by Cython from that same ``.py``: the
``.pxd`` only declares C types for the classes and locals of the source (Cython's "augmenting
.pxd"), so each piece of math is still written once, in Python, and the interpreted module and
the compiled one compute the same IEEE doubles in the same order (tests/test_compiled.py holds
their runs equal to the bit). The compiled modules are optional: without Cython or a C compiler,
or with RTEXO_PURE_PYTHON=1, the package installs and runs as plain Python, only slower.

Beside each compiled module goes ``<module file>.source-sha256``, the SHA-256 of the .py and .pxd
it was built from: rtexo/compiled.py imports a compiled module only while its sources still hash
to that, and the source otherwise (an edited checkout never runs stale compiled code).
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent
PACKAGES = ("rtexo", "sim_plant")
DIGEST_SUFFIX = ".source-sha256"


def source_digest(py: Path) -> str:
    """SHA-256 over the module's .py and its .pxd (rtexo/compiled.py computes the same)."""
    h = hashlib.sha256()
    for part in (py, py.with_suffix(".pxd")):
        h.update(part.read_bytes())
    return h.hexdigest()


class BuildExt(build_ext):
    """build_ext that records, beside each module it built (in the build folder, and in the source
    tree when it builds in place, as an editable install does), the digest of its sources."""

    def run(self):
        super().run()
        build_py = self.get_finalized_command("build_py")
        for ext in self.extensions:
            digest = source_digest(ROOT.joinpath(*ext.name.split(".")).with_suffix(".py"))
            for out in self._get_inplace_equivalent(build_py, ext):
                if os.path.exists(out):      # an optional extension that failed leaves nothing
                    Path(out + DIGEST_SUFFIX).write_text(digest + "\n")

    def get_outputs(self):
        outs = super().get_outputs()
        return outs + [o + DIGEST_SUFFIX for o in outs]


def _extensions() -> list:
    sources = sorted(p.with_suffix(".py") for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.pxd"))
    if os.environ.get("RTEXO_PURE_PYTHON") or not sources:
        return []
    try:
        from Cython.Build import cythonize
    except ImportError:
        print("rtexo: Cython is not installed: installing the pure-Python modules only")
        return []
    try:
        # the .pxd is the one source of C types: the .py's annotations stay documentation
        exts = cythonize([str(p.relative_to(ROOT)) for p in sources], quiet=True, nthreads=os.cpu_count() or 1,
                         compiler_directives={"language_level": 3, "binding": True, "embedsignature": True,
                                              "annotation_typing": False})
    except Exception as exc:                 # noqa: BLE001 - e.g. a Cython this code was not tried with
        print(f"rtexo: Cython could not translate the hot modules ({exc}): installing the pure-Python modules only")
        return []
    for ext in exts:
        ext.optional = True                  # no C compiler: warn and install the .py alone
        # IEEE doubles as the interpreter computes them: no contraction of a*b+c into an FMA
        ext.extra_compile_args = ["-O2", "-ffp-contract=off", "-fno-fast-math"]
    return exts


setup(ext_modules=_extensions(), cmdclass={"build_ext": BuildExt})
