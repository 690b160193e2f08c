"""./omniguide: one entry point for the workspace. The bash launcher bootstraps, then runs this.

Each verb is a small function; the work lives in omniguide_core (ROS-free) or in the node graph.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from . import paths
from .hosts import HostsError


def _cmd_test(args: argparse.Namespace, extra: list[str]) -> int:
    from .testing import run_tests
    return run_tests(extra)


def _cmd_model_run(args: argparse.Namespace, extra: list[str]) -> int:
    from omniguide_core.evaluation.runner import run_model_scenario
    from omniguide_core.scenario.files import load_scenario

    from .report import print_summary
    if load_scenario(args.scenario, args.set or []).robots:
        print("omniguide model run: the core model simulates one robot: the scenario without its robots key",
              file=sys.stderr)
    metrics, files = run_model_scenario(args.scenario, Path(args.out), overrides=args.set or [])
    print_summary(metrics, files, Path(args.out))
    return 0


def _cmd_demo(args: argparse.Namespace, extra: list[str]) -> int:
    out = Path(args.out)
    scenario = args.scenario
    _apply_transport(args)
    from .orchestrate import graph_available, run_graph_scenario
    from .report import print_summary
    if graph_available():
        metrics, files = run_graph_scenario(scenario, out, overrides=args.set or [],
                                            restart_policy=args.restart_policy, view=_view(args),
                                            executor=args.executor)
    else:
        from omniguide_core.evaluation.runner import run_model_scenario
        metrics, files = run_model_scenario(scenario, out, overrides=args.set or [])
    print_summary(metrics, files, out)
    return 0


def _cmd_scenario_run(args: argparse.Namespace, extra: list[str]) -> int:
    _apply_transport(args)
    if args.robots is not None or args.robot or _fleet_scenario(args):
        return _run_fleet(args)
    from .orchestrate import run_graph_scenario
    from .report import print_summary
    metrics, files = run_graph_scenario(args.scenario, Path(args.out), overrides=args.set or [],
                                        record_bag=not args.no_bag, restart_policy=args.restart_policy,
                                        view=_view(args), mode=args.mode, executor=args.executor,
                                        hosts=args.hosts, first_dds_use=True, link_faults=args.link_down)
    print_summary(metrics, files, Path(args.out))
    return 0


def _fleet_scenario(args: argparse.Namespace) -> bool:
    """The scenario names a fleet (its robots key)."""
    from omniguide_core.scenario.files import load_scenario
    return bool(load_scenario(args.scenario, args.set or []).robots)


def _run_fleet(args: argparse.Namespace) -> int:
    from .fleet import FleetError, print_fleet_summary, run_fleet
    alone = [flag for flag, given in (("--hosts", args.hosts), ("--link-down", args.link_down), ("--view", args.view),
                                      ("--no-bag", args.no_bag), ("--restart-policy restart", args.restart_policy == "restart"),
                                      ("--mode realtime", args.mode == "realtime")) if given]
    if alone:
        raise FleetError(f"a fleet (--robots, a scenario's robots) runs each robot's graph recorded, in lockstep, on "
                         f"this host; without {', '.join(alone)}")
    if args.robots is None and not _fleet_scenario(args):
        raise FleetError("--robot K:KEY=VALUE needs --robots N or a scenario with robots")
    fleet = run_fleet(args.scenario, Path(args.out), args.robots, overrides=args.set or [], robot_overrides=args.robot)
    print_fleet_summary(fleet, Path(args.out))
    return 0


def _cmd_report(args: argparse.Namespace, extra: list[str]) -> int:
    from .report import print_summary, report_from_bag
    metrics, files = report_from_bag(Path(args.bag), Path(args.out))
    print_summary(metrics, files, Path(args.out))
    return 0


def _cmd_scenario_list(args: argparse.Namespace, extra: list[str]) -> int:
    from omniguide_core.scenario.locations import list_scenarios
    for name in list_scenarios():
        print(name)
    return 0


def _view(args: argparse.Namespace) -> tuple[str, int] | None:
    """(host, port) of the live view a run was asked to serve (--view), else None."""
    return (args.host, args.port) if getattr(args, "view", False) else None


def _add_restart_policy(parser: argparse.ArgumentParser) -> None:
    from .orchestrate import MAX_RESTARTS
    parser.add_argument("--restart-policy", choices=("stop", "restart"), default="stop",
                        help="when a node dies: stop the graph (default), or start the node again "
                             f"(not after a configuration error, at most {MAX_RESTARTS} times)")


def _add_executor(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--executor", choices=("single", "events"), default=None,
                        help="the nodes' rclpy executor: single (SingleThreadedExecutor) or events "
                             "(rclpy.experimental.EventsExecutor); default: $OMNIGUIDE_EXECUTOR, else events")


def _add_transport(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--transport", choices=("shm", "udp"), default=None,
                        help="the nodes' DDS transport on one host: shm (rmw_fastrtps's shared memory) or udp "
                             "(UDP on 127.0.0.1 only: a node killed mid-run cannot hold the others, README "
                             "Reliability); default: $OMNIGUIDE_TRANSPORT, else shm")


def _apply_transport(args: argparse.Namespace) -> None:
    """--transport into the environment every graph of this process reads (dds.TRANSPORT_ENV)."""
    from .dds import TRANSPORT_ENV, graph_transport
    if getattr(args, "transport", None):
        os.environ[TRANSPORT_ENV] = args.transport
    graph_transport(os.environ)     # a bad $OMNIGUIDE_TRANSPORT is refused before anything starts


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="omniguide", description=__doc__)
    verbs = parser.add_subparsers(dest="verb", required=True)

    p = verbs.add_parser("test", help="run every test (pytest; extra arguments go to pytest)")
    p.set_defaults(func=_cmd_test, passthrough=True)

    p = verbs.add_parser("demo", help="the main job: the whole graph on the default scenario")
    p.add_argument("--scenario", default="museum_tour")
    p.add_argument("--out", default=str(paths.repo_root() / "runs" / "demo"))
    p.add_argument("--set", action="append", metavar="KEY=VALUE")
    _add_restart_policy(p)
    _add_executor(p)
    _add_transport(p)
    from .view import add_view_arguments
    add_view_arguments(p, flag=True)
    p.set_defaults(func=_cmd_demo)

    model = verbs.add_parser("model", help="the ROS-free core model").add_subparsers(dest="model_verb", required=True)
    p = model.add_parser("run", help="integrate the core dynamics with a controller on a scenario (no ROS)")
    p.add_argument("scenario")
    p.add_argument("--out", required=True)
    p.add_argument("--set", action="append", metavar="KEY=VALUE")
    p.set_defaults(func=_cmd_model_run)
    from . import figures
    figures.add_parser(model)

    scenario = verbs.add_parser("scenario", help="scenarios on the ROS graph").add_subparsers(dest="scenario_verb", required=True)
    p = scenario.add_parser("run", help="run the node graph on a scenario")
    p.add_argument("scenario")
    p.add_argument("--out", required=True)
    p.add_argument("--set", action="append", metavar="KEY=VALUE")
    p.add_argument("--no-bag", action="store_true", help="do not record DIR/bag")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep (default: deterministic, paced by the slowest node and the recorder) "
                        "or realtime (a wall timer steps the physics; the recorder counts what it loses)")
    _add_restart_policy(p)
    _add_executor(p)
    _add_transport(p)
    add_view_arguments(p, flag=True)
    p.add_argument("--hosts", nargs="+", metavar="HOST[:NODE,...]",
                   help="run the nodes on emulated hosts (network namespaces; needs root): 'robot,infra' "
                        "puts simulator, bridge, controller on robot and zigbee_emulator, localizer, ekf and "
                        "the recorder on infra; or place them yourself, 'robot:simulator,bridge,controller "
                        "infra:zigbee_emulator,localizer,ekf,recorder' (an unplaced recorder goes on the last host)")
    p.add_argument("--link-down", action="append", default=[], metavar="HOST@SIM_S:DOWN_S",
                   help="with --hosts: pull HOST's cable at SIM_S seconds of simulated time for DOWN_S wall "
                        "seconds (its switch port down, then up); repeat for more outages")
    p.add_argument("--robots", type=int, metavar="N",
                   help="a fleet: N robots on one floor, each its own graph under /robot_K (frames robot_K/...), "
                        "sharing one ZigBee emulator; robot K's scenario has seed + K - 1 (and its entry of the "
                        "scenario's robots list); OUT/robot_K/ per robot. A scenario with robots is a fleet without it")
    p.add_argument("--robot", action="append", default=[], metavar="K:KEY=VALUE",
                   help="in a fleet: a scenario override of robot K only (its start, route, seed...)")
    p.set_defaults(func=_cmd_scenario_run)
    p = scenario.add_parser("list", help="list the shipped scenarios")
    p.set_defaults(func=_cmd_scenario_list)
    from . import experiment_figures
    experiment_figures.add_parser(scenario)

    p = verbs.add_parser("report", help="metrics.json and pictures recomputed from a run's bag")
    p.add_argument("bag")
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_report)

    from . import bag, bench, calibrate, run, topic, view
    for module in (run, topic, bag, calibrate, bench, view):
        module.add_parser(verbs)
    from . import interface, node, param, service  # ros2cli stand-ins: service, param, node, interface
    for module in (service, param, node, interface):
        module.add_parser(verbs)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    # Verbs that pass their arguments through (test -> pytest) must not be parsed by argparse.
    if argv and argv[0] == "test":
        return _cmd_test(argparse.Namespace(), argv[1:])
    args, extra = parser.parse_known_args(argv)
    if extra and not getattr(args, "passthrough", False):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        return int(args.func(args, extra) or 0)
    except KeyboardInterrupt:
        return 130
    except HostsError as exc:
        # A placement that cannot work, or a machine that does not let this process make hosts.
        if os.environ.get("OMNIGUIDE_TRACEBACK"):
            raise
        print(f"omniguide: error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as exc:
        # Config and scenario errors are user errors: one clear line, no traceback.
        if os.environ.get("OMNIGUIDE_TRACEBACK"):
            raise
        print(f"omniguide: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
