"""Bounds on everything that crosses a node boundary (ROS-free).

Every node checks requests against these before doing any work, and every message or
log line that echoes a request goes through :func:`clip_text`. The numbers are generous
for any real use and small enough that a hostile peer cannot make a node allocate,
compute or log much: an id is a short name, a task file a few kilobytes.
"""
from __future__ import annotations

import math

#: Longest object id, skill name, task name or path accepted (characters).
MAX_NAME_CHARS = 256
#: Largest task YAML text accepted in a request or read from a task file (bytes).
MAX_TASK_YAML_BYTES = 64 * 1024
#: Most objects in a scene message.
MAX_OBJECTS = 64
#: Longest part of a request quoted back in an error message or a log line.
MAX_ECHO_CHARS = 80
#: Positions (m) farther than this from the robot base on any axis are refused: the
#: UR5 reaches 0.85 m, so this only rejects nonsense (1e300, a unit mistake).
MAX_ABS_POSITION_M = 10.0
#: Object sizes (m) must lie in (0, MAX_OBJECT_SIZE_M].
MAX_OBJECT_SIZE_M = 2.0
#: Largest skill time budget (s) a request may ask for.
MAX_TIMEOUT_S = 3600.0
#: Seeds are int64 on the wire; the reset seed must lie in [-1, MAX_SEED] (-1: next).
MAX_SEED = 2**63 - 1


def clip_text(value, limit: int = MAX_ECHO_CHARS) -> str:
    """``repr``-like short form of a request value for messages and logs.

    >>> clip_text('x' * 1000, 8)
    "'xxxxxxxx...' (1000 chars)"
    """
    text = str(value)
    shown = repr(text)
    # Cut after repr: escapes (a \U000e0077 is 10 characters) can make a text 10x longer.
    if len(shown) <= limit + 2:
        return shown
    return f'{shown[:limit + 1]}...{shown[0]} ({len(text)} chars)'


def check_name(value: str, what: str, limit: int = MAX_NAME_CHARS) -> str | None:
    """None when ``value`` is an acceptable name, else the reason it is not."""
    if len(value) > limit:
        return f'{what} is {len(value)} characters long; the limit is {limit}'
    if '\0' in value:
        return f'{what} contains a NUL character'
    return None


def check_finite(value: float, what: str, low: float, high: float) -> str | None:
    """None when ``low <= value <= high`` and finite, else the reason it is not."""
    if not math.isfinite(value):
        return f'{what} must be a finite number, got {value}'
    if not low <= value <= high:
        return f'{what} must lie in [{low:g}, {high:g}], got {value:g}'
    return None


#: Longest error message (characters) a node sends back or logs for one request.
MAX_ERROR_CHARS = 1000
#: Deepest nesting of lists and mappings accepted in task YAML (a task file needs ~6).
MAX_YAML_DEPTH = 32
#: Quaternions in scene messages with a norm in this range are normalised; others (a
#: zero, a unit mistake) are refused. An all-zero quaternion still means identity.
QUATERNION_NORM_RANGE = (0.5, 2.0)
#: Largest std (m) of the perception noise a skill server may be started with: 10 cm of
#: noise already makes every pick miss.
MAX_POSE_NOISE_STD_M = 0.1
#: Smallest default skill time budget (s) a skill server accepts (the range is (0, max]).
MIN_TIMEOUT_S = 0.001
#: SceneState.episode is a uint32: the reset counters (sim node, skill server) wrap here
#: instead of overflowing.
EPISODE_MODULUS = 2**32


def clip_message(text: str, limit: int = MAX_ERROR_CHARS) -> str:
    """A message of at most ``limit`` characters (error responses and log lines): cut,
    with the original length said at the end."""
    if len(text) <= limit:
        return text
    tail = f'... ({len(text)} chars)'
    return text[:limit - len(tail)] + tail
