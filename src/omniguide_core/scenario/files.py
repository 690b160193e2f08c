"""Scenario files: read one by name or path with command-line overrides applied
(:func:`load_scenario`), and write one (:func:`dump_scenario`). The schema is
:mod:`omniguide_core.scenario.schema`'s.

Command-line overrides are ``dotted.key=value`` strings, the value parsed as YAML:
``controller.feedback=truth``, ``plant.k=0.009``, ``trajectory.goal=[0, 1, 1.5708]``.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from omniguide_core.scenario.locations import list_scenarios, scenario_path
from omniguide_core.scenario.schema import (
    Scenario,
    ScenarioError,
    robot_documents,
    scenario_from_dict,
    scenario_to_dict,
    thaw,
)

# --------------------------------------------------------------------------------------------
# YAML: YAML 1.1 (PyYAML) reads 1e-3 as a string; accept YAML 1.2 floats in files and --set
# --------------------------------------------------------------------------------------------

class _Loader(yaml.SafeLoader):
    pass


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+
                   |[-+]?\.[0-9_]+[eE][-+]?[0-9]+)$""", re.X),
    list("-+0123456789."))


def _parse_yaml(text: str, where: str) -> Any:
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        raise ScenarioError(where, f"not valid YAML: {exc}") from exc


def apply_overrides(document: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """A copy of ``document`` with each ``dotted.key=value`` applied (value parsed as YAML)."""
    result = thaw(document)
    for override in overrides:
        if not isinstance(override, str) or "=" not in override:
            raise ScenarioError(str(override), "an override must look like 'dotted.key=value'")
        dotted, text = (part.strip() for part in override.split("=", 1))
        parts = dotted.split(".")
        if not all(parts):
            raise ScenarioError(dotted, "empty key in override")
        value = _parse_yaml(text, dotted)
        node = result
        for depth, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                raise ScenarioError(".".join(parts[:depth + 1]), f"is not a mapping, cannot set '{dotted}'")
            node = child
        node[parts[-1]] = value
    return result


def load_scenario(name_or_path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Read, override and validate a scenario: a file stem under scenarios_dir() or a path."""
    path = scenario_path(name_or_path)
    if not path.is_file():
        raise ScenarioError(str(name_or_path), f"no such scenario file {path} "
                                               f"(known: {', '.join(list_scenarios()) or 'none'})")
    document = _parse_yaml(path.read_text(), str(path))
    if isinstance(document, Mapping):
        document = apply_overrides(document, overrides)
    return scenario_from_dict(document, default_name=path.stem, source=str(path))


def load_fleet(name_or_path: str | Path, overrides: Sequence[str] = (), robots: int | None = None,
               robot_overrides: Mapping[int, Sequence[str]] | None = None) -> list[Scenario]:
    """Each robot's scenario of a fleet: the file (with ``overrides``), its ``robots`` key or
    ``robots`` robots (the file's per-robot mappings kept, the rest the scenario at seed + k - 1),
    then robot k's own ``robot_overrides[k]``."""
    path = scenario_path(name_or_path)
    base = load_scenario(path, overrides)   # validates the file, robots included
    document = apply_overrides(_parse_yaml(path.read_text(), str(path)), overrides)
    if robots is not None:
        given = list(document.get("robots") or []) if isinstance(document.get("robots"), list) else []
        document["robots"] = (given + [{}] * robots)[:robots] if robots > 1 else None
    scenarios = []
    for k, robot_document in enumerate(robot_documents(document), start=1):
        robot_document = apply_overrides(robot_document, list((robot_overrides or {}).get(k, [])))
        scenarios.append(scenario_from_dict(robot_document, default_name=base.name, source=str(path)))
    return scenarios


def dump_scenario(scenario: Scenario) -> str:
    """scenario_to_dict as YAML text, keys in schema order."""
    return yaml.safe_dump(scenario_to_dict(scenario), sort_keys=False, default_flow_style=None)
