"""rtexo.config: config/paper.yaml carries the paper's constants, and every bad config is refused
with a ConfigError naming the file, the exact key path and what was expected."""
from __future__ import annotations

import copy
import dataclasses

import pytest
import yaml

from rtexo.config import ConfigError, load_config


def test_paper_config_has_the_papers_constants(cfg, paper_yaml_path):
    r = cfg.robot
    assert r.theta == (2.351, 0.084, 0.102, 2.288, 0.175, 38.465, 1.825)           # (46)
    assert r.torque_limits == (200.0, 15.0)                                          # T_i
    p = r.properties                                                                  # Sect. 4.1
    assert (p.mu_m, p.mu_M, p.mu_Mi, p.k_c, p.k_ci) == (0.088, 2.533, (2.526, 0.213), 0.146, (0.136, 0.084))
    assert (p.f_m, p.f_M, p.f_Mi, p.B_gi) == (0.175, 2.288, (2.288, 0.175), (40.29, 1.825))
    assert (cfg.cycle.dt, cfg.cycle.duration, cfg.cycle.steps) == (0.001, 36.0, 36_000)
    assert cfg.trajectory.omega == 1.0                                                # (48)-(49)
    assert cfg.plant.initial_q == (1.0, 0.5) and cfg.plant.initial_dq == (0.0, 0.0)
    imp = cfg.impedance
    assert (imp.H_E[1], imp.D_E[1], imp.K_E[1], imp.B_ep, imp.B_ev, imp.B_ea) == (2.0, 25.0, 10.0, 0.85, 0.15, 0.3)
    assert cfg.emg.M_e == (0.0, 8.5) and cfg.emg.L_e_ratio == 0.9                     # (47)
    biceps, triceps = cfg.emg.muscles
    assert (biceps.name, biceps.k_A, biceps.pennation_deg, biceps.f_M0, biceps.r) == ("biceps", -2.0, 0.0, 400.0, 0.0153)
    assert (triceps.name, triceps.k_A, triceps.pennation_deg, triceps.f_M0, triceps.r) == (
        "triceps", -2.0, 10.0, 600.0, 0.01)
    assert biceps.h == triceps.h == (-2.06, 6.16, -3.13) and biceps.l == triceps.l == 0.8
    js = cfg.controllers.jsic                                                         # (50)-(51)
    assert (js.M_P, js.L_P, js.M_D) == ((40.0, 2.0), (36.0, 1.8), (40.0, 2.0))
    jt = cfg.controllers.jstc
    assert (jt.M_P, jt.L_P, jt.M_D) == ((40.0, 4.0), (36.0, 3.6), (40.0, 4.0))
    assert jt.M_a == (2.939, 0.105, 0.127, 2.86, 0.219, 48.081, 2.281)
    assert jt.phi0 == (2.88, 0.103, 0.125, 2.803, 0.214, 47.119, 2.235)
    ts = cfg.controllers.tsic
    assert (ts.theta_k, ts.theta_k0, ts.lambda_) == ((0.45, 0.45), (0.5, 0.6), 10.0)
    assert ts.theta_d0 == (2.0, 0.15, 0.15, 30.0, 1.05)
    assert (ts.H_E, ts.D_E, ts.K_E) == ((2.0, 2.0), (50.0, 50.0), (150.0, 150.0))
    assert cfg.source == str(paper_yaml_path)


def test_default_config_is_the_paper_config(cfg):
    assert load_config() == cfg


def test_config_is_frozen(cfg):
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.robot.torque_limits = (1.0, 1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.controllers.jsic.K_P = (1.0, 1.0)


# ------------------------------------------------------------------------------------------------
# errors: each mutation of the paper's YAML -> the exact key path


def _set(path, value):
    def mutate(raw):
        node = raw
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return mutate


def _delete(path):
    def mutate(raw):
        node = raw
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
    return mutate


MUTATIONS = {
    "unknown key at top level": (_set(["bogus"], 1), "bogus"),
    "unknown nested key": (_set(["controllers", "jsic", "K_I"], [1.0, 1.0]), "controllers.jsic.K_I"),
    "unknown key in a list item": (_set(["emg", "muscles", 1, "colour"], "red"), "emg.muscles[1].colour"),
    "string for a number": (_set(["controllers", "jsic", "K_P", 1], "fast"), "controllers.jsic.K_P[1]"),
    "number for a list": (_set(["robot", "torque_limits"], 200.0), "robot.torque_limits"),
    "boolean for a number": (_set(["cycle", "dt"], True), "cycle.dt"),
    "scalar for a section": (_set(["controllers", "jsic"], 5), "controllers.jsic"),
    "list of wrong length": (_set(["robot", "theta"], [1.0, 2.0, 3.0]), "robot.theta"),
    "variable list of wrong length": (_set(["controllers", "jstc", "phi0"], [1.0] * 6), "controllers.jstc.phi0"),
    "k_A below -3": (_set(["emg", "muscles", 1, "k_A"], -4), "emg.muscles[1].k_A"),
    "k_A zero": (_set(["emg", "muscles", 0, "k_A"], 0), "emg.muscles[0].k_A"),
    "negative torque limit": (_set(["robot", "torque_limits", 1], -15.0), "robot.torque_limits[1]"),
    "dt too large": (_set(["cycle", "dt"], 0.5), "cycle.dt"),
    "not one of the choices": (_set(["emg", "on_bad_channel"], "ignore"), "emg.on_bad_channel"),
    "missing required key": (_delete(["cycle", "dt"]), "cycle.dt"),
    "missing section": (_delete(["impedance"]), "impedance"),
    "missing key in a list item": (_delete(["emg", "muscles", 0, "f_M0"]), "emg.muscles[0].f_M0"),
    "L_P > M_P (JS-IC)": (_set(["controllers", "jsic", "L_P", 1], 2.5), "controllers.jsic.L_P[1]"),
    "L_P > M_P (JS-TC)": (_set(["controllers", "jstc", "L_P", 0], 41.0), "controllers.jstc.L_P[0]"),
    "aliased key keeps its YAML name": (_set(["controllers", "tsic", "lambda"], -1.0), "controllers.tsic.lambda"),
    "ramp ends before it starts": (_set(["wearer", "ramp_end_s"], 4.0), "wearer.ramp_end_s"),
}


def _write(tmp_path, raw, name="mutated.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
    return path


@pytest.mark.parametrize("case", list(MUTATIONS))
def test_config_error_names_file_key_path_and_expectation(tmp_path, paper_yaml, case):
    mutate, key_path = MUTATIONS[case]
    raw = copy.deepcopy(paper_yaml)
    mutate(raw)
    path = _write(tmp_path, raw)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    err = info.value
    msg = str(err)
    assert err.path == key_path
    assert f"{path}: {key_path}: expected " in msg
    assert msg.startswith(str(path))


def test_unmutated_copy_loads(tmp_path, paper_yaml, cfg):
    # guards the mutation test: the round trip through yaml.safe_dump itself is valid
    loaded = load_config(_write(tmp_path, copy.deepcopy(paper_yaml)))
    assert loaded == cfg


def test_invalid_yaml_syntax(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("robot:\n  theta: [1, 2\ncycle: {dt: 0.001}\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: expected valid YAML")
    assert "line 3" in msg


def test_missing_file(tmp_path):
    path = tmp_path / "nowhere.yaml"
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: expected ")
    assert "no such file" in str(info.value)


@pytest.mark.parametrize("text, got", [("", "None"), ("- 1\n- 2\n", "[1, 2]"), ("just a string\n", "'just a string'")])
def test_top_level_must_be_a_mapping(tmp_path, text, got):
    path = tmp_path / "odd.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value) == f"{path}: (top level): expected a mapping of Config fields, got {got}"


def test_python_side_alias_is_an_unknown_key(tmp_path, paper_yaml):
    raw = copy.deepcopy(paper_yaml)
    raw["controllers"]["tsic"]["lambda_"] = 5.0
    with pytest.raises(ConfigError) as info:
        load_config(_write(tmp_path, raw))
    assert info.value.path == "controllers.tsic.lambda_"
