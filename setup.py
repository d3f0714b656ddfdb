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

import functools
import os
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent


@functools.cache
def _compiled_module():
    """rtexo/compiled.py, loaded by its path (importing the package itself is not needed to build it):
    its source_digest is the one definition of what a build was made from."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("_rtexo_compiled", ROOT / "rtexo" / "compiled.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class BuildExt(build_ext):
    """build_ext that builds every module afresh (``force``: no reuse decided by file times) and
    records, beside each module it built in this run, the digest its sources had before the build
    (and still have after it). A module whose compile failed, or whose sources changed meanwhile,
    gets no digest, so rtexo/compiled.py runs its source; digests left from earlier builds are
    removed first. In place (an editable install) the digest goes beside the copy in the source
    tree; an install from the checkout that is not in place never touches the source tree."""

    def finalize_options(self):
        super().finalize_options()
        self.force = True
        if self.parallel is None:            # the C compiles of the modules side by side
            self.parallel = os.cpu_count() or 1

    def run(self):
        compiled = _compiled_module()
        build_py = self.get_finalized_command("build_py")
        self._built = set()
        if self.inplace:                     # a module's .pxd removed: its old build must go too
            for orphan in compiled.orphan_builds(ROOT):
                print(f"rtexo: removing {orphan.relative_to(ROOT)}: its module has no .pxd any more")
                orphan.unlink()
                Path(str(orphan) + compiled.DIGEST_SUFFIX).unlink(missing_ok=True)
        for ext in self.extensions:
            ext._rtexo_digest = compiled.source_digest(ext.name, ROOT)
            inplace_file, regular_file = self._get_inplace_equivalent(build_py, ext)
            for out in (regular_file, inplace_file) if self.inplace else (regular_file,):
                Path(out + compiled.DIGEST_SUFFIX).unlink(missing_ok=True)
        super().run()

    def build_extension(self, ext):
        super().build_extension(ext)         # raises when the compile failed (optional: then a warning)
        compiled = _compiled_module()
        if compiled.source_digest(ext.name, ROOT) != ext._rtexo_digest:
            print(f"rtexo: {ext.name}: its sources changed during the build; it runs as Python until rebuilt")
            return
        out = self.get_ext_fullpath(ext.name)
        Path(out + compiled.DIGEST_SUFFIX).write_text(ext._rtexo_digest + "\n")
        self._built.add(ext.name)

    def copy_extensions_to_source(self):
        super().copy_extensions_to_source()
        compiled = _compiled_module()
        build_py = self.get_finalized_command("build_py")
        for ext in self.extensions:
            if ext.name in self._built:
                inplace_file, regular_file = self._get_inplace_equivalent(build_py, ext)
                self.copy_file(regular_file + compiled.DIGEST_SUFFIX, inplace_file + compiled.DIGEST_SUFFIX,
                               level=self.verbose)

    def get_outputs(self):
        outs = super().get_outputs()
        suffix = _compiled_module().DIGEST_SUFFIX
        return outs + [o + suffix for o in outs if os.path.exists(o + suffix)]


def _extensions() -> list:
    compiled = _compiled_module()
    sources = [compiled.module_source(name) for name in compiled.hot_modules()]
    if compiled.env_flag("RTEXO_PURE_PYTHON") or not sources:
        return []
    try:
        from Cython.Build import cythonize
    except ImportError:
        print("rtexo: Cython is not installed: installing the pure-Python modules only")
        return []
    exts = []
    for py in sources:
        try:
            # the .pxd is the one source of C types: the .py's annotations stay documentation;
            # nonecheck: a None where a typed object is expected raises, as in Python, never crashes
            exts += cythonize([str(py.relative_to(ROOT))], quiet=True, force=True,
                              compiler_directives={"language_level": 3, "binding": True, "embedsignature": True,
                                                   "annotation_typing": False, "nonecheck": True})
        except Exception as exc:             # noqa: BLE001 - e.g. a Cython this code was not tried with
            print(f"rtexo: Cython could not translate {py.relative_to(ROOT)} ({exc}): it runs as Python")
    for ext in exts:
        ext.optional = True                  # no C compiler: warn and install the .py alone
        # IEEE doubles as the interpreter computes them: no contraction of a*b+c into an FMA
        ext.extra_compile_args = ["-O2", "-ffp-contract=off", "-fno-fast-math"]
    return exts


setup(ext_modules=_extensions(), cmdclass={"build_ext": BuildExt})
