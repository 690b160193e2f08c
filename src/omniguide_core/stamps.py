"""How a node treats a message's stamp against the last one it acted on (ROS-free).

Sim-time stamps arrive in order on a reliable topic, but not always: the lockstep simulator
re-sends a period nobody answered, a transport may deliver late, and a bag replay or a restarted
simulator starts /clock over. The rule of thumb of ROS time sources (rclcpp's TimeSource, tf2's
buffer, robot_localization's reset on a time jump): a stamp a little older than the last one is
late and dropped; one far older is a jump back, and the node starts its history over.
"""
from __future__ import annotations

import enum
import math


class StampOrder(enum.Enum):
    FIRST = "first"          # nothing before it
    NEW = "new"              # later than the last: act on it
    RESEND = "resend"        # the same stamp again: answer again, change no state
    LATE = "late"            # older, within the jump threshold: drop it
    JUMP_BACK = "jump_back"  # much older: time restarted, reset the history


def order_of(stamp_s: float, last_s: float | None, jump_back_s: float) -> StampOrder:
    """Where ``stamp_s`` falls against ``last_s``; a jump back is more than ``jump_back_s`` older."""
    if not math.isfinite(stamp_s):
        raise ValueError(f"stamp must be finite, got {stamp_s}")
    if last_s is None:
        return StampOrder.FIRST
    if stamp_s > last_s:
        return StampOrder.NEW
    if stamp_s == last_s:
        return StampOrder.RESEND
    return StampOrder.JUMP_BACK if last_s - stamp_s > jump_back_s else StampOrder.LATE
