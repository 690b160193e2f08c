"""The QoS of the loop's topics, in one place.

Reliable, and deep: a subscriber that stalls (a loaded 2-core machine, a GC pause) must not lose
periods. With depth 50 a reader frozen for 0.6 s lost 251 of 1200 messages; with 1000, none.
"""
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

LOOP_QOS_DEPTH = 1000
RELIABLE = QoSProfile(depth=LOOP_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
# State that changes rarely and that a late joiner must still get (an initial pose, the brake line).
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# A command stream whose reader acts on the newest sample only (a motor driver in realtime): a
# backlog of older ones on a loaded machine would be applied seconds late.
NEWEST_ONLY = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
