"""The compiled hot path (setup.py): modules with a .pxd beside their .py are compiled by Cython
from that same source. These tests hold that the build compiled each of them, that the compiled
and the interpreted modules compute the same bits, and that an edited source is never shadowed
by a stale build (rtexo/compiled.py)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE = bool(os.environ.get("RTEXO_PURE_PYTHON"))

_DIGESTS = """
import hashlib, json, sys
import numpy as np
import rtexo.compiled
from rtexo.config import load_config
from rtexo.simulate import plant_faults, simulate
config, controller, duration, emg_fault, drive_fault = sys.argv[1:6]
cfg = load_config(config)
faults = plant_faults(cfg, emg_fault or None, drive_fault or None) if emg_fault or drive_fault else None
r = simulate(cfg, controller, "synthetic", duration=float(duration), faults=faults, log=lambda *a, **k: None)
print(rtexo.compiled.summary(), file=sys.stderr)
digest = lambda b: hashlib.sha256(b).hexdigest()
print(r.state.shape[0], *(digest(np.ascontiguousarray(a).tobytes()) for a in (r.state, r.truth)),
      digest(repr(list(r.events)).encode()), digest(json.dumps(r.counters, sort_keys=True, default=str).encode()))
print(json.dumps(r.counters, default=str), file=sys.stderr)
"""


def _run(code: str, *args: str, interpreted: bool = False) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "RTEXO_INTERPRETED"}
    if interpreted:
        env["RTEXO_INTERPRETED"] = "1"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, timeout=300,
                          cwd=ROOT)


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


@pytest.mark.parametrize("config, controller, duration, emg_fault, drive_fault", [
    ("config/paper.yaml", "jsic", "1.5", "", ""),
    ("config/paper.yaml", "tsic", "1.0", "", ""),
    ("config/exo4dof.yaml", "jsic", "1.2", "", ""),
    # the degraded and fault paths: a clipped, a humming and a lead-off channel (tau_e degraded and
    # restored), then an EMCY from drive 2 (FAULT, quick stop)
    ("config/paper.yaml", "jsic", "2.6", "clip:ch1@0.5+0.3,hum:ch2@0.9+0.5,leadoff:ch1@1.6+0.3", "emcy:2@2.2")])
def test_compiled_and_interpreted_runs_are_bit_identical(config, controller, duration, emg_fault, drive_fault):
    """The same simulate run with the compiled modules and with RTEXO_INTERPRETED=1 (their .py):
    the same samples, the same plant truth, the same events and counters, bit for bit (the .pxd
    only declares C types; the C is built without FMA contraction, so every double is the
    interpreter's)."""
    if PURE:
        pytest.skip("built with RTEXO_PURE_PYTHON=1")
    args = (str(ROOT / config), controller, duration, emg_fault, drive_fault)
    compiled = _run(_DIGESTS, *args)
    interpreted = _run(_DIGESTS, *args, interpreted=True)
    assert compiled.returncode == 0 and interpreted.returncode == 0, compiled.stderr + interpreted.stderr
    mode = compiled.stderr.splitlines()[-2]
    n = mode.split()[3] if mode.startswith("compiled ") else None
    assert mode == f"compiled {n} of {n} hot modules", mode            # every hot module it used, compiled
    assert interpreted.stderr.splitlines()[-2].startswith("compiled 0 of"), interpreted.stderr
    assert compiled.stdout.split() == interpreted.stdout.split()
    assert int(compiled.stdout.split()[0]) > 400
    if drive_fault:
        counters = json.loads(compiled.stderr.splitlines()[-1])
        assert counters["final_state"] == "FAULT" and "EMCY" in str(counters["fault"]), counters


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


def test_a_build_that_failed_or_was_left_behind_never_runs(tmp_path):
    """setup.py and the guard together, on a copy of the tree with one hot module (the GSFs): a
    build records its sources; an edit makes it stale; a rebuild whose C compile fails leaves the
    old compiled file without a record, so the source runs; once its .pxd is removed, that old
    build is never imported, and the next build in place deletes it."""
    pytest.importorskip("Cython")
    tree = tmp_path / "tree"
    skip = shutil.ignore_patterns("*.so", "*.c", "*.source-sha256", "__pycache__", "*.pxd")
    for folder in ("rtexo", "sim_plant", "config", "tools"):
        shutil.copytree(ROOT / folder, tree / folder, ignore=skip)
    for name in ("setup.py", "pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, tree / name)
    shutil.copy(ROOT / "rtexo" / "gsf.pxd", tree / "rtexo" / "gsf.pxd")
    env = {k: v for k, v in os.environ.items() if k not in ("RTEXO_INTERPRETED", "RTEXO_PURE_PYTHON")}

    def build(**extra):
        res = subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"], cwd=tree,
                             env={**env, **extra}, capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]

    def probe() -> tuple[str, str]:
        res = subprocess.run([sys.executable, "-c", "import rtexo.compiled as c, rtexo.gsf as g; "
                              "print(c.status().get('rtexo.gsf', 'not-hot'), g.__file__)"],
                             cwd=tree, env={**env, "PYTHONPATH": str(tree)}, capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stderr
        state, path = res.stdout.split()
        assert Path(path).parent == tree / "rtexo", path           # the copy's module, not the checkout's
        return state, Path(path).name

    so = lambda: sorted(p.name for p in (tree / "rtexo").glob("gsf.*.so"))  # noqa: E731
    build()
    assert so() and probe() == ("compiled", so()[0])
    gsf = tree / "rtexo" / "gsf.py"
    gsf.write_text(gsf.read_text() + "\n# edited after the build\n")
    assert probe() == ("stale", "gsf.py")
    build(CC="false")                       # the C compile fails: optional, the install goes on
    assert so(), "the old compiled file is still there"
    assert probe() == ("stale", "gsf.py")   # ... but without a record of its sources it never runs
    (tree / "rtexo" / "gsf.pxd").unlink()   # the module leaves the compiled path
    assert probe() == ("not-hot", "gsf.py")    # not a hot module; its old build is not imported
    build()
    assert not so(), "the build in place removes the old compiled file"
