"""A fleet: N robots on one floor, each its own namespaced graph, sharing one reader network.

``./omniguide scenario run SCENARIO --robots N`` runs robot k (1..N) as the one-robot graph does,
under the namespace ``/robot_k``: its simulator, bridge, controller, localizer and EKF publish
``/robot_k/odom``, ``/robot_k/odometry/filtered``... with tf frames ``robot_k/base_link`` and
``robot_k/odom`` (the ``map`` is the floor's), and its recorder writes ``OUT/robot_k/bag``.
One ZigBee emulator, in the root namespace, is the readers: it hears every robot's tag
(``/robot_k/sim/ground_truth``) and publishes every reading on ``/zigbee/rssi`` with the tag's id
(channel ``tag_id`` = k - 1); each robot's localizer and EKF take their own tag's only.

Each robot's lockstep loop is a clock of its own (``/robot_k/clock``: its nodes get
``-r /clock:=/robot_k/clock``): the robots do not wait for each other, and robot k's run is the
one-robot run of its scenario, reading for reading (its tag draws from its own seeded stream; the
site's radio field is shared). The robots' plants are separate PyBullet worlds: robots do not
collide. Robot k's scenario is the given one with ``seed`` + k - 1, then its ``--robot K:KEY=VALUE``
overrides (start, route, seed...).
"""
from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import yaml

from omniguide_core.localization.run_params import use_site_survey
from omniguide_core.scenario.files import load_fleet, load_scenario
from omniguide_core.scenario.realism import surveys_its_site
from omniguide_core.scenario.schema import Scenario, scenario_to_dict

from .orchestrate import (
    LOCALIZATION_TOPICS,
    NODE_EXECUTABLES,
    RECORDER,
    RECORDER_STOP_GRACE_S,
    STARTUP_TIMEOUT_S,
    Graph,
    GraphError,
    _hold_signals,
    _raise_keyboard_interrupt,
    private_ros_env,
    start_gate,
)
from .process_stats import cpu_seconds
from .progress import Progress
from .run_params import (
    build_run_params,
    calibrate_by_site_survey,
    pace_by_recorder,
    relax_fail_safes_for_fleet,
    relax_watchdog_for_lockstep,
    write_params_file,
)
from .supervisor import LOOP_TOPICS, namespace_ros_args

ROBOT_NODES = ("simulator", "bridge", "controller", "localizer", "ekf")
SHARED_EMULATOR = "zigbee_emulator"
MAX_ROBOTS = 16


class FleetError(ValueError):
    """A fleet that cannot be run as asked (count, per-robot overrides)."""


def robot_namespace(k: int) -> str:
    return f"/robot_{k}"


def parse_robot_overrides(items: Sequence[str], robots: int) -> dict[int, list[str]]:
    """``['2:seed=5', '2:initial_pose=[1,0,0]']`` -> {2: ['seed=5', 'initial_pose=[1,0,0]']}."""
    per_robot: dict[int, list[str]] = {}
    for item in items:
        index, sep, override = item.partition(":")
        if not sep or not index.strip().isdigit() or "=" not in override:
            raise FleetError(f"--robot '{item}': expected K:KEY=VALUE, K a robot 1..{robots}")
        k = int(index)
        if not 1 <= k <= robots:
            raise FleetError(f"--robot '{item}': robot {k} is not one of 1..{robots} (--robots {robots})")
        per_robot.setdefault(k, []).append(override)
    return per_robot


def fleet_scenarios(scenario_ref: str, robots: int | None = None, overrides: Sequence[str] = (),
                    robot_overrides: Sequence[str] = ()) -> list[Scenario]:
    """Robot k's scenario: the given one at seed + k - 1 with its mapping of the scenario's
    ``robots`` list, then its own ``--robot`` overrides. ``robots``: how many (default: the
    scenario's ``robots``)."""
    if robots is not None and not 1 <= robots <= MAX_ROBOTS:
        raise FleetError(f"--robots must be 1..{MAX_ROBOTS}, got {robots}")
    count = robots if robots is not None else max(1, len(load_scenario(scenario_ref, list(overrides)).robots))
    per_robot = parse_robot_overrides(robot_overrides, count)
    return load_fleet(scenario_ref, list(overrides), robots=count, robot_overrides=per_robot)


def robot_run_params(k: int, scenario: Scenario, scenario_file: Path, mode: str) -> dict[str, dict[str, Any]]:
    """Robot k's nodes' parameters: the one-robot run's, with its frames and its tag (its site
    survey, if any, is the fleet's one: calibrate_on_the_shared_site)."""
    params = build_run_params(scenario, scenario_file, mode, survey_site=False)
    if mode == "lockstep":
        relax_watchdog_for_lockstep(params)
        relax_fail_safes_for_fleet(params)
    pace_by_recorder(params, mode, recorded=True)
    for name in ROBOT_NODES:
        params[name]["frame_prefix"] = f"robot_{k}/"
    for name in ("localizer", "ekf"):
        params[name]["tag_id"] = k - 1
    return params


def shared_emulator_params(robot_params: Sequence[dict[str, dict[str, Any]]]) -> dict[str, Any]:
    """The one emulator of the floor: robot 1's (the site: readers, radio field), every robot's tag
    with its own seed. Wall time: the robots' clocks differ, its readings carry their tags' stamps."""
    emulator = dict(robot_params[0]["zigbee_emulator"])
    emulator["tags"] = [robot_namespace(k).lstrip("/") for k in range(1, len(robot_params) + 1)]
    emulator["tag_seeds"] = [int(params["zigbee_emulator"]["seed"]) for params in robot_params]
    emulator["use_sim_time"] = False
    return emulator


def calibrate_on_the_shared_site(scenarios: Sequence[Scenario], robot_params: Sequence[dict[str, dict[str, Any]]]) -> None:
    """A fleet that surveys its site (scenario.realism.surveys_its_site) has one floor, robot 1's
    (shared_emulator_params): every robot's localizer and EKF get that survey, not one of the
    site its own seed would make."""
    if surveys_its_site(scenarios[0]):
        rows, model = calibrate_by_site_survey(robot_params[0], shared_emulator_params(robot_params))
        for params in robot_params[1:]:
            use_site_survey(params, rows, model)


def write_robot_params_file(path: Path, namespace: str, node_params: dict[str, dict[str, Any]]) -> None:
    """One robot's --params-file: its nodes by full name (/robot_1/simulator)."""
    document = {f"{namespace}/{name}": {"ros__parameters": node_params[name]} for name in ROBOT_NODES}
    path.write_text(yaml.safe_dump(document, sort_keys=False))


def robot_recorder_command(bag_dir: Path, namespace: str, fused: bool) -> list[str]:
    """Robot k's recorder: its own topics and the shared readings, paced on its clock."""
    ready = [namespace + topic for topic in LOOP_TOPICS]
    if fused:
        ready += [namespace + t for name in ("ekf", "localizer") for t in LOCALIZATION_TOPICS[name]]
        ready += LOCALIZATION_TOPICS[SHARED_EMULATOR]
    others = f"^(?!{namespace}/|/zigbee/rssi$)"
    return [sys.executable, "-m", "omniguide_cli.bag", "record", "-a", "-e", others, "-o", str(bag_dir),
            "--namespace", namespace, "--node-name", RECORDER, "--exact-node-name", "--diagnostics",
            "--progress", "--ready-topics", *ready]


def run_fleet(scenario_ref: str, out: Path, robots: int | None = None, overrides: Sequence[str] = (),
              robot_overrides: Sequence[str] = (), mode: str = "lockstep") -> dict:
    """Run the fleet; OUT/robot_k/ (bag, metrics.json, pictures) per robot, OUT/metrics.json for all."""
    if mode != "lockstep":
        raise FleetError("a fleet runs in lockstep (each robot on its own clock); --mode realtime is one robot's")
    scenarios = fleet_scenarios(scenario_ref, robots, overrides, robot_overrides)
    robots = len(scenarios)
    out.mkdir(parents=True, exist_ok=True)
    robot_params, namespaces = [], []
    for k, scenario in enumerate(scenarios, start=1):
        robot_dir = out / f"robot_{k}"
        robot_dir.mkdir(parents=True, exist_ok=True)
        scenario_file = robot_dir / "scenario.yaml"
        scenario_file.write_text(yaml.safe_dump(scenario_to_dict(scenario), sort_keys=False))
        robot_params.append(robot_run_params(k, scenario, scenario_file, mode))
        namespaces.append(robot_namespace(k))
    fused = bool(robot_params[0]["ekf"].get("enabled"))
    if fused:
        calibrate_on_the_shared_site(scenarios, robot_params)
    env, domain_lock = private_ros_env()
    graph = Graph(out, out / "params.yaml", env, nodes={})
    if fused:
        shared_file = out / "zigbee_emulator.params.yaml"
        write_params_file(shared_file, {SHARED_EMULATOR: shared_emulator_params(robot_params)})
        graph.add_node(SHARED_EMULATOR, *NODE_EXECUTABLES[SHARED_EMULATOR], SHARED_EMULATOR, shared_file, [])
    for k, (namespace, params) in enumerate(zip(namespaces, robot_params), start=1):
        params_file = out / f"robot_{k}" / "params.yaml"
        write_robot_params_file(params_file, namespace, params)
        for name in ROBOT_NODES:
            if params[name].get("enabled", True):
                graph.add_node(f"robot_{k}.{name}", *NODE_EXECUTABLES[name], name, params_file,
                               namespace_ros_args(namespace))
        bag_dir = out / f"robot_{k}" / "bag"
        if bag_dir.exists():
            import shutil
            shutil.rmtree(bag_dir)
        graph.add_process(f"robot_{k}.{RECORDER}", robot_recorder_command(bag_dir, namespace, fused))
    gates = []
    try:
        for namespace, params in zip(namespaces, robot_params):
            expected = [n for n in ROBOT_NODES if params[n].get("enabled", True)] + [RECORDER]
            gates.append(start_gate(env, expected, recorded=True, robot_namespace=namespace))
    except BaseException:
        for gate in gates:
            gate.close()
        if domain_lock is not None:
            domain_lock.close()
        raise
    previous_sigterm = signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
    previous_sigint = signal.signal(signal.SIGINT, signal.default_int_handler)
    interrupted = False
    began = time.monotonic()
    wall_s: dict[str, float] = {}
    cpu_s: dict[str, float | None] = {}
    sims = [f"robot_{k}.simulator" for k in range(1, robots + 1)]
    try:
        print(f"[omniguide] fleet of {robots} on {scenarios[0].name}: starting {len(graph.nodes)} processes "
              f"(ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, {mode}); logs in {out / 'logs'}", flush=True)
        graph.start()
        for gate in gates:
            gate.wait_for_nodes(timeout=STARTUP_TIMEOUT_S, check=graph.handle_deaths)
        print(f"[omniguide] fleet up after {time.monotonic() - began:.1f} s", flush=True)
        run_began = time.monotonic()
        for gate in gates:
            gate.start_simulation()
        total_s = max(float(params["simulator"]["duration_s"]) for params in robot_params)
        progress = Progress(total_s)
        while any(graph.nodes[sim].process.poll() is None for sim in sims):
            graph.handle_deaths(expected=set(sims))
            for sim in sims:
                if sim not in wall_s and graph.nodes[sim].process.poll() is not None:
                    wall_s[sim] = time.monotonic() - run_began
            for node in graph.running():
                cpu_s[node.name] = cpu_seconds(node.process.pid) or cpu_s.get(node.name)
            times = [gate.sim_time() or 0.0 for gate in gates]
            progress.update(min(times))
            time.sleep(0.2)
        progress.close()
        for sim in sims:
            wall_s.setdefault(sim, time.monotonic() - run_began)
            if graph.nodes[sim].process.returncode != 0:
                raise GraphError(graph.report_death(graph.nodes[sim]))
    except KeyboardInterrupt:
        interrupted = True
        print("[omniguide] interrupted: stopping the fleet", file=sys.stderr, flush=True)
    finally:
        _hold_signals()
        graph.interrupt(sims)
        for gate in gates:
            gate.settle(0.3, tick=graph.note_exits)
        graph.stop([name for name in graph.nodes if not name.endswith(f".{RECORDER}")])
        exit_codes = graph.stop(grace_s=RECORDER_STOP_GRACE_S)
        for gate in gates:
            gate.close()
        signal.signal(signal.SIGINT, previous_sigint)
        signal.signal(signal.SIGTERM, previous_sigterm)
        if domain_lock is not None:
            domain_lock.close()
        (out / "exit_codes.json").write_text(json.dumps(
            {"exit_codes": exit_codes, "events": graph.events, "stop_s": graph.stop_s}, indent=2))
    if interrupted:
        raise KeyboardInterrupt
    return fleet_report(out, scenarios, namespaces, robot_params, wall_s, cpu_s, exit_codes, mode)


def fleet_report(out: Path, scenarios, namespaces, robot_params, wall_s, cpu_s, exit_codes, mode) -> dict:
    """Every robot's report from its bag, and the fleet's metrics.json."""
    from .report import report_from_bag
    per_robot = {}
    for k, (scenario, namespace) in enumerate(zip(scenarios, namespaces), start=1):
        name = f"robot_{k}"
        run_info = {"wall_s": wall_s[f"{name}.simulator"], "mode": mode, "namespace": namespace,
                    "exit_codes": {n.split(".", 1)[1]: c for n, c in exit_codes.items() if n.startswith(name + ".")},
                    "bag": str(out / name / "bag")}
        metrics, _ = report_from_bag(out / name / "bag", out / name, scenario=scenario, run_info=run_info)
        per_robot[name] = metrics
    summaries = {name: robot_summary(m) for name, m in per_robot.items()}
    fleet = {"robots": len(scenarios), "scenario": scenarios[0].name, "mode": mode,
             "per_robot": summaries, "fleet": fleet_totals(summaries),
             "cost": fleet_cost(robot_params, wall_s, cpu_s),
             "readings_by_tag": readings_by_tag(out / "robot_1" / "bag") if robot_params[0]["ekf"].get("enabled") else {},
             "exit_codes": exit_codes}
    (out / "metrics.json").write_text(json.dumps(fleet, indent=2, sort_keys=True, default=str))
    return fleet


def robot_summary(metrics: dict) -> dict:
    """What the fleet's metrics keep of one robot's: its errors and its bag's losses."""
    summary = {key: metrics.get(key) for key in ("tracking", "localization", "control")}
    summary["bag"] = {"lost_messages": metrics.get("bag", {}).get("lost_messages")}
    return summary


def fleet_totals(summaries: dict[str, dict]) -> dict:
    """The fleet's worst and mean robot, and what its bags lost in all."""
    totals: dict[str, Any] = {}
    for section, key in (("tracking", "rms_cm"), ("localization", "fused_rms_cm"), ("localization", "odom_rms_cm")):
        values = [(s.get(section) or {}).get(key) for s in summaries.values()]
        values = [v for v in values if v is not None]
        if values:
            totals[f"{section}_{key}_max"] = max(values)
            totals[f"{section}_{key}_mean"] = sum(values) / len(values)
    lost = [s["bag"]["lost_messages"] for s in summaries.values()]
    totals["lost_messages"] = None if None in lost else sum(lost)
    return totals


def readings_by_tag(bag_dir: Path) -> dict[str, int]:
    """The shared /zigbee/rssi as one robot's recorder saw it: readings per tag id."""
    from .bag import read_messages
    counts: dict[str, int] = {}
    for _, msg in read_messages(bag_dir, ["/zigbee/rssi"]).get("/zigbee/rssi", []):
        channels = {c.name: c.values for c in msg.channels}
        tags = channels.get("tag_id") or [0.0] * len(msg.points)
        for tag in tags:
            counts[str(int(tag))] = counts.get(str(int(tag)), 0) + 1
    return counts


def print_fleet_summary(fleet: dict, out: Path) -> None:
    print(f"fleet of {fleet['robots']} on {fleet['scenario']} ({fleet['mode']}); per robot in {out}/robot_K/")
    for name, robot in sorted(fleet["per_robot"].items()):
        tracking, loc = robot.get("tracking") or {}, robot.get("localization") or {}
        cost = fleet["cost"]["per_robot"][name]
        print(f"  {name}: tracking rms {tracking.get('rms_cm')} cm, fused rms {loc.get('fused_rms_cm')} cm, "
              f"bag lost {robot['bag']['lost_messages']}, {cost['sim_s']:g} s simulated in {cost['wall_s']:g} s, "
              f"{cost['cpu_s_per_sim_s']:g} CPU s per simulated s")
    if fleet.get("readings_by_tag"):
        print(f"  /zigbee/rssi readings by tag: {fleet['readings_by_tag']}, shared emulator "
              f"{fleet['cost']['zigbee_emulator_cpu_s']} CPU s")


def fleet_cost(robot_params, wall_s: dict[str, float], cpu_s: dict[str, float | None]) -> dict:
    """CPU seconds per simulated second: per robot (its nodes and recorder) and of the shared emulator."""
    per_robot = {}
    for k, params in enumerate(robot_params, start=1):
        sim_s = float(params["simulator"]["duration_s"])
        nodes = {n: c for n, c in cpu_s.items() if n.startswith(f"robot_{k}.") and c is not None}
        per_robot[f"robot_{k}"] = {"sim_s": sim_s, "wall_s": round(wall_s[f"robot_{k}.simulator"], 2),
                                   "cpu_s": round(sum(nodes.values()), 2),
                                   "cpu_s_per_sim_s": round(sum(nodes.values()) / sim_s, 4),
                                   "cpu_s_by_node": {n.split(".", 1)[1]: round(c, 2) for n, c in nodes.items()}}
    emulator = cpu_s.get(SHARED_EMULATOR)
    return {"per_robot": per_robot, "zigbee_emulator_cpu_s": None if emulator is None else round(emulator, 2)}
