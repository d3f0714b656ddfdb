"""A Foxglove layout for any configuration: the arm in a 3D panel (its URDF from the recording's
``robot_description`` topic, posed by its ``transforms``), and Plot panels of the paper's figures
for every joint with the config's bounds (Fig. 1: tau_e of each joint with muscles, with M_e;
Fig. 2: xi; Fig. 3: tau_i with +-T_i, one panel per joint; Fig. 4: the impedance filter of the
last joint with muscles), the loop timing, the events and the latest sample.

``layout(cfg)`` is pure (a dict, the JSON Foxglove imports); ``rtexo-telemetry layout`` writes it.
config/foxglove/rtexo.json is this layout of config/paper.yaml and config/foxglove/exo4dof.json
that of config/exo4dof.yaml (tests/test_foxglove.py holds both equal to a fresh one).
"""
from __future__ import annotations

import json

from rtexo.recording import (description_topic, log_topic, state_topic, timing_topic, transforms_topic,
                             truth_topic)

PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
BOUND = "#d62728"
TRUTH = "#000000"


def _series(value, label: str, color: str) -> dict:
    return {"value": value if isinstance(value, str) else f"{value:g}", "enabled": True,
            "timestampMethod": "receiveTime", "label": label, "color": color}


def _plot(title: str, paths: list[dict]) -> dict:
    return {"foxglovePanelTitle": title, "paths": paths, "showLegend": True, "legendDisplay": "floating",
            "showPlotValuesInLegend": False, "showXAxisLabels": True, "showYAxisLabels": True, "isSynced": True,
            "xAxisVal": "timestamp", "sidebarDimension": 240}


def _split(direction: str, leaves: list, percentage: float | None = None):
    """A balanced binary split of ``leaves`` (panel ids or nodes) in one direction."""
    if len(leaves) == 1:
        return leaves[0]
    half = (len(leaves) + 1) // 2
    node = {"direction": direction, "first": _split(direction, leaves[:half]),
            "second": _split(direction, leaves[half:])}
    node["splitPercentage"] = percentage if percentage is not None else round(100.0 * half / len(leaves), 2)
    return node


def layout(cfg) -> dict:
    """The Foxglove layout of ``cfg`` (a validated rtexo config)."""
    from rtexo.recording import RobotDescription
    robot = cfg.robot.name
    S, T = state_topic(robot), truth_topic(robot)
    names, limits = cfg.joint_names, cfg.torque_limits
    n = cfg.n_joints
    M_e = tuple(cfg.emg.M_e)
    with_muscles = [i for i in range(n) if M_e[i] > 0]
    color = {i: PALETTE[i % len(PALETTE)] for i in range(n)}
    panels: dict[str, dict] = {}

    root = RobotDescription.of(cfg).frames().root
    panels["3D!arm"] = {
        "foxglovePanelTitle": f"{robot}: the arm at the measured q",
        "followTf": root, "followMode": "follow-pose",
        "cameraState": {"distance": 2.5, "perspective": True, "phi": 60, "thetaOffset": 45,
                        "targetOffset": [0, 0, 0], "target": [0, 0, 0], "targetOrientation": [0, 0, 0, 1],
                        "fovy": 45, "near": 0.01, "far": 100},
        "scene": {"meshUpAxis": "z_up", "transforms": {"showLabel": True}},
        "transforms": {}, "topics": {transforms_topic(robot): {"visible": True}},
        "layers": {
            "grid": {"layerId": "foxglove.Grid", "instanceId": "grid", "label": "Grid", "visible": True,
                     "frameLocked": True, "frameId": root, "size": 2, "divisions": 20, "lineWidth": 1,
                     "color": "#248eff", "position": [0, 0, 0], "rotation": [0, 0, 0], "order": 1},
            "arm": {"layerId": "foxglove.Urdf", "instanceId": "arm", "label": f"{robot} (URDF)", "visible": True,
                    "frameLocked": True, "sourceType": "topic", "topic": description_topic(robot),
                    "framePrefix": "", "displayMode": "visual", "order": 2},
        },
    }
    fig1 = []
    for i in with_muscles:
        j = i + 1
        fig1 += [_series(f"{S}.tau_e{j}", f"tau_e{j} from EMG (controller)", color[i]),
                 _series(f"{T}.tau_e{j}", f"tau_e{j} acting on the arm (plant truth)", TRUTH),
                 _series(M_e[i], f"M_e{j} = {M_e[i]:g} Nm, bound (12)", BOUND)]
    bounds = ", ".join(f"M_e{i + 1} = {M_e[i]:g} Nm" for i in with_muscles)
    if fig1:
        panels["Plot!fig1"] = _plot(f"Fig. 1: joint torque from EMG, Nm ({bounds})", fig1)
    panels["Plot!fig2"] = _plot("Fig. 2: impedance error xi, rad",
                                [_series(f"{S}.xi{i + 1}", f"xi{i + 1} ({names[i]})", color[i]) for i in range(n)])
    for i in range(n):
        j = i + 1
        panels[f"Plot!fig3joint{j}"] = _plot(
            f"Fig. 3: applied torque tau{j} ({names[i]}), Nm (T_{j} = {limits[i]:g} Nm)",
            [_series(f"{S}.tau{j}", f"tau{j}", color[i]), _series(limits[i], f"+T_{j}", BOUND),
             _series(-limits[i], f"-T_{j}", BOUND)])
    e = (with_muscles or [n - 1])[-1] + 1
    panels["Plot!fig4"] = _plot(f"Fig. 4: impedance filter output, {names[e - 1]}",
                                [_series(f"{S}.qe{e}", f"qe{e} (rad)", PALETTE[0]),
                                 _series(f"{S}.dqe{e}", f"dqe{e} (rad/s)", PALETTE[2]),
                                 _series(f"{S}.ddqe{e}", f"ddqe{e} (rad/s^2)", PALETTE[3])])
    panels["Plot!timing"] = _plot("Loop timing, us (1 s windows; live view and rtexo-telemetry record only)",
                                  [_series(f"{timing_topic(robot)}.latency_us.p99", "wake-up latency p99", PALETTE[0]),
                                   _series(f"{timing_topic(robot)}.compute_us.p99", "compute p99", PALETTE[2]),
                                   _series(f"{timing_topic(robot)}.period_us.max", "period max", "#7f7f7f")])
    panels["RosOut!events"] = {"foxglovePanelTitle": "Controller events (state changes, warnings, faults)",
                               "searchTerms": [], "minLogLevel": 1, "topicToRender": log_topic(robot)}
    panels["RawMessages!state"] = {"foxglovePanelTitle": "Latest state sample", "topicPath": S, "diffTopicPath": "",
                                   "diffMethod": "custom", "diffEnabled": False, "showFullMessageForDiff": False}

    figures = [p for p in ("Plot!fig1", "Plot!fig2") if p in panels]
    torques = [f"Plot!fig3joint{i + 1}" for i in range(n)]
    plots = _split("column", [_split("row", figures), _split("row", torques), _split("row", ["Plot!fig4", "Plot!timing"])])
    side = {"direction": "column", "splitPercentage": 50, "first": "3D!arm",
            "second": {"direction": "column", "splitPercentage": 55, "first": "RosOut!events",
                       "second": "RawMessages!state"}}
    return {"configById": panels, "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1},
            "layout": {"direction": "row", "splitPercentage": 65, "first": plots, "second": side}}


def dumps(cfg) -> str:
    """The layout as the JSON file Foxglove imports (stable: the same config, the same bytes)."""
    return json.dumps(layout(cfg), indent=2, ensure_ascii=False) + "\n"
