"""Declare parameters up front (one schema per node) and read them back validated."""
from __future__ import annotations

import math
from typing import Any, Mapping

from rclpy.node import Node

from .runtime import ConfigError


def declare_and_read(node: Node, schema: Mapping[str, Any]) -> dict[str, Any]:
    """Declare every parameter of ``schema`` (name -> default) and return their values.

    The default fixes the type: a value of another type in a params file is refused by rclpy
    at declaration, which we turn into a ConfigError naming the parameter. Floats must be finite.
    """
    values: dict[str, Any] = {}
    for name, default in schema.items():
        try:
            param = node.declare_parameter(name, default)
        except Exception as exc:  # rclpy raises InvalidParameterTypeException and friends
            raise ConfigError(f"parameter '{name}': {exc}") from exc
        value = param.value
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"parameter '{name}' must be finite, got {value}")
        if isinstance(value, (list, tuple)):
            value = list(value)
            if any(isinstance(v, float) and not math.isfinite(v) for v in value):
                raise ConfigError(f"parameter '{name}' must be finite, got {value}")
        values[name] = value
    return values


def require_positive(values: Mapping[str, Any], *names: str) -> None:
    for name in names:
        if not values[name] > 0:
            raise ConfigError(f"parameter '{name}' must be > 0, got {values[name]}")


def require_choice(values: Mapping[str, Any], name: str, choices: tuple[str, ...]) -> None:
    if values[name] not in choices:
        raise ConfigError(f"parameter '{name}' must be one of {', '.join(choices)}, got '{values[name]}'")
