"""./omniguide test: every test, with DDS isolated to this run.

Each run gets its own ROS_DOMAIN_ID and localhost-only discovery, so two runs on one machine
(or a test run beside a demo) never see each other's nodes; the test modules' fixtures claim a
domain of their own inside it (claimed_ros_domain). pytest's exit code is returned as
is, except that "no tests collected" (5) is a failure, not a pass.
"""
from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from .dds import claim_domain_id
from .paths import repo_root

_RUN_DOMAIN_LOCK = None

TEST_PATHS = ["src/omniguide_core/tests", "omniguide_sim/test", "omniguide_fpga_bridge/test",
              "omniguide_control/test", "omniguide_localization/test", "test"]
PYTEST_NO_TESTS_COLLECTED = 5
# What decides which participants a node discovers: a test module's nodes must find only each other.
DISCOVERY_ENV_KEYS = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS")


def isolated_ros_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """A copy of the environment with a private ROS_DOMAIN_ID and localhost discovery."""
    env = dict(os.environ if base is None else base)
    if "OMNIGUIDE_TEST_DOMAIN_ID" not in env:
        # Held by this process (the pytest parent) for the whole run; test modules claim their own.
        global _RUN_DOMAIN_LOCK
        domain, _RUN_DOMAIN_LOCK = claim_domain_id(os.getpid())
        env["OMNIGUIDE_TEST_DOMAIN_ID"] = str(domain)
    env["ROS_DOMAIN_ID"] = env["OMNIGUIDE_TEST_DOMAIN_ID"]
    env["OMNIGUIDE_DOMAIN_ID"] = env["OMNIGUIDE_TEST_DOMAIN_ID"]   # graphs the tests start use it too
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


@contextmanager
def claimed_ros_domain(seed: int) -> Iterator[int]:
    """A domain id claimed from ``seed``, in os.environ with localhost-only discovery for the block.

    Set in this process's environment (not a copy) because rclpy.init and the subprocesses a test
    starts read it from there; restored, and the id released, after the block.
    """
    domain, lock = claim_domain_id(seed)
    saved = {key: os.environ.get(key) for key in DISCOVERY_ENV_KEYS}
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    os.environ.pop("ROS_STATIC_PEERS", None)
    try:
        yield domain
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        lock.close()


def run_tests(pytest_args: list[str]) -> int:
    root = repo_root()
    env = isolated_ros_env()
    env["PYTHONPATH"] = os.pathsep.join([str(root / "src"), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.setdefault("MPLBACKEND", "Agg")
    paths = [p for p in TEST_PATHS if (root / p).is_dir()]
    selected = pytest_args if any(not a.startswith("-") for a in pytest_args) else paths + pytest_args
    cmd = [sys.executable, "-m", "pytest", *selected]
    print(f"[omniguide] ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} {' '.join(cmd)}", flush=True)
    code = subprocess.call(cmd, cwd=root, env=env)
    if code == PYTEST_NO_TESTS_COLLECTED:
        print("[omniguide] pytest collected no tests: that is a failure", file=sys.stderr)
        return 1
    return code
