"""Where things are: the repository root (config/, runs/) seen from an installed or a source tree."""
from __future__ import annotations

import os
from pathlib import Path


def repo_root() -> Path:
    """OMNIGUIDE_ROOT (set by ./omniguide), else the source tree this file sits in, else the cwd."""
    env = os.environ.get("OMNIGUIDE_ROOT")
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / "config" / "robot.yaml").exists():
            return parent
    return Path.cwd()


def config_dir() -> Path:
    return Path(os.environ.get("OMNIGUIDE_CONFIG_DIR", repo_root() / "config"))
