"""Build step for the compiled hot path (everything else is in pyproject.toml).

A module with a ``.pxd`` file beside its ``.py`` is compiled by Cython from that same ``.py``: the
``.pxd`` only declares C types for the classes and locals of the source (Cython's "augmenting
.pxd"), so each piece of math is still written once, in Python, and the interpreted module and
the compiled one compute the same IEEE doubles in the same order (tests/test_compiled.py holds
their runs equal to the bit). The compiled modules are optional: without Cython or a C compiler,
or with RTEXO_PURE_PYTHON=1, the package installs and runs as plain Python, only slower.

Beside each compiled module goes ``<module file>.source-sha256``, the SHA-256 of the .py and .pxd
it was built from (and of the modules it cimports): rtexo/compiled.py imports a compiled module only
while its sources still hash to that, and the source otherwise (an edited checkout never runs stale
compiled code).
"""
from __future__ import annotations

import os
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent
PACKAGES = ("rtexo", "sim_plant")


def _compiled_module():
    """rtexo/compiled.py, loaded by its path (importing the package itself is not needed to build it):
    its source_digest is the one definition of what a build was made from."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("_rtexo_compiled", ROOT / "rtexo" / "compiled.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class BuildExt(build_ext):
    """build_ext that records, beside each module it built (in the build folder, and in the source
    tree when it builds in place, as an editable install does), the digest of its sources."""

    def finalize_options(self):
        super().finalize_options()
        if self.parallel is None:            # the C compiles of the modules side by side
            self.parallel = os.cpu_count() or 1

    def run(self):
        super().run()
        build_py = self.get_finalized_command("build_py")
        for ext in self.extensions:
            compiled = _compiled_module()
            digest = compiled.source_digest(ext.name, ROOT)
            for out in self._get_inplace_equivalent(build_py, ext):
                if os.path.exists(out):      # an optional extension that failed leaves nothing
                    Path(out + compiled.DIGEST_SUFFIX).write_text(digest + "\n")

    def get_outputs(self):
        outs = super().get_outputs()
        return outs + [o + _compiled_module().DIGEST_SUFFIX for o in outs]


def _extensions() -> list:
    sources = sorted(p.with_suffix(".py") for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.pxd"))
    if os.environ.get("RTEXO_PURE_PYTHON") or not sources:
        return []
    try:
        from Cython.Build import cythonize
    except ImportError:
        print("rtexo: Cython is not installed: installing the pure-Python modules only")
        return []
    exts = []
    for py in sources:
        try:
            # the .pxd is the one source of C types: the .py's annotations stay documentation
            exts += cythonize([str(py.relative_to(ROOT))], quiet=True,
                              compiler_directives={"language_level": 3, "binding": True, "embedsignature": True,
                                                   "annotation_typing": False})
        except Exception as exc:             # noqa: BLE001 - e.g. a Cython this code was not tried with
            print(f"rtexo: Cython could not translate {py.relative_to(ROOT)} ({exc}): it runs as Python")
    for ext in exts:
        ext.optional = True                  # no C compiler: warn and install the .py alone
        # IEEE doubles as the interpreter computes them: no contraction of a*b+c into an FMA
        ext.extra_compile_args = ["-O2", "-ffp-contract=off", "-fno-fast-math"]
    return exts


setup(ext_modules=_extensions(), cmdclass={"build_ext": BuildExt})
