"""The compiled hot path (setup.py): modules with a .pxd beside their .py are compiled by Cython
from that same source. These tests hold that the build compiled each of them, that the compiled
and the interpreted modules compute the same bits, and that an edited source is never shadowed
by a stale build (rtexo/compiled.py)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE = bool(os.environ.get("RTEXO_PURE_PYTHON"))

_DIGESTS = """
import hashlib, sys
import numpy as np
import rtexo.compiled
from rtexo.config import load_config
from rtexo.simulate import simulate
config, controller, duration = sys.argv[1], sys.argv[2], float(sys.argv[3])
r = simulate(load_config(config), controller, "synthetic", duration=duration, log=lambda *a, **k: None)
print(rtexo.compiled.summary(), file=sys.stderr)
print(r.state.shape[0], *(hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest() for a in (r.state, r.truth)))
"""


def _run(code: str, *args: str, interpreted: bool = False) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "RTEXO_INTERPRETED"}
    if interpreted:
        env["RTEXO_INTERPRETED"] = "1"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, timeout=300)


def test_every_hot_module_is_compiled():
    """Every module with a .pxd was compiled and runs compiled (a .pxd that Cython cannot
    translate, or a C compile that failed, leaves the pure-Python module: it must not go unseen)."""
    if PURE:
        pytest.skip("built with RTEXO_PURE_PYTHON=1")
    from rtexo.compiled import hot_modules
    mods = hot_modules()
    assert mods and len(mods) == len(list(ROOT.glob("rtexo/**/*.pxd"))) + len(list(ROOT.glob("sim_plant/**/*.pxd")))
    res = _run("import importlib, json, sys, rtexo.compiled as c\n"
               "for m in sys.argv[1:]: importlib.import_module(m)\n"
               "print(json.dumps(c.status()))", *mods)
    assert res.returncode == 0, res.stderr
    status = json.loads(res.stdout)
    assert status == {m: "compiled" for m in mods}, status


@pytest.mark.parametrize("config, controller, duration", [
    ("config/paper.yaml", "jsic", "2.5"), ("config/paper.yaml", "tsic", "1.2"), ("config/exo4dof.yaml", "jsic", "1.5")])
def test_compiled_and_interpreted_runs_are_bit_identical(config, controller, duration):
    """The same simulate run with the compiled modules and with RTEXO_INTERPRETED=1 (their .py):
    the same samples and the same plant truth, bit for bit (the .pxd only declares C types; the
    C is built without FMA contraction, so every double is the interpreter's)."""
    if PURE:
        pytest.skip("built with RTEXO_PURE_PYTHON=1")
    compiled = _run(_DIGESTS, str(ROOT / config), controller, duration)
    interpreted = _run(_DIGESTS, str(ROOT / config), controller, duration, interpreted=True)
    assert compiled.returncode == 0 and interpreted.returncode == 0, compiled.stderr + interpreted.stderr
    assert "compiled 0 of" not in compiled.stderr and "compiled 0 of" in interpreted.stderr, \
        (compiled.stderr, interpreted.stderr)
    assert compiled.stdout.split() == interpreted.stdout.split()
    assert int(compiled.stdout.split()[0]) > 500


def test_an_edited_source_is_not_shadowed_by_its_stale_build():
    """A module whose .py (or .pxd) no longer hashes to what its build was made from runs from
    its source, with a warning on stderr that says how to rebuild; so does every compiled module
    whose .pxd cimports it (its compiled types would not be the ones that module now defines)."""
    if PURE:
        pytest.skip("built with RTEXO_PURE_PYTHON=1")
    from rtexo.compiled import cimports
    assert "rtexo.impedance" in cimports("rtexo.control")
    res = _run("import rtexo.compiled as c\n"
               "real = c.source_digest\n"
               "c.source_digest = lambda name, root=c._ROOT: '0' * 64 if name == 'rtexo.impedance' else real(name, root)\n"
               "import rtexo.control, rtexo.impedance, rtexo.model\n"
               "from rtexo.config import load_config\n"
               "chain = rtexo.control.ControlChain(load_config(None), 'jsic')   # the two sources work together\n"
               "st = c.status()\n"
               "print(rtexo.impedance.__file__, rtexo.control.__file__, rtexo.model.__file__)\n"
               "print(st['rtexo.impedance'], st['rtexo.control'], st['rtexo.model'])")
    assert res.returncode == 0, res.stderr
    files, states = res.stdout.splitlines()
    imp, control, model = files.split()
    assert imp.endswith("impedance.py") and control.endswith("control.py") and not model.endswith(".py"), files
    assert states.split() == ["stale", "stale", "compiled"]
    assert "rtexo.impedance: its compiled build is older than its sources" in res.stderr
    assert "make setup" in res.stderr
