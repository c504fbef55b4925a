"""The reflex's feedback e_t, defined once: what the diagram feeds the GRU and what Stage II reads
from a demonstration, in this order (``ReflexGRU``'s ``feedback`` input).

| field | size | in the diagram | in a demonstration |
|---|---|---|---|
| ``{arm}.tcp_pose`` | 9 | the station's ``{arm}.tcp_pose`` | ``x_slave`` |
| ``{arm}.gate`` | 1 | the arm's ``ContactGate`` output g | the same gate run on the logged wrench |

Both arms' TCP poses (left, right), then both gates. No wrench and no velocity: a reflex fed
the wrench learns to echo it (the demonstrations' F_intent is a linear function of the measured
force, R² 0.89–0.97) — positive force feedback through its delay — and one fed the TCP velocity
turns the Phase II spring into a learned velocity push (net negative damping, measured on the
first shipped reflexes). The gate carries the contact state, and the pose where the arm is.
"""

from __future__ import annotations

ARMS = ("left", "right")
FEEDBACK = tuple((f"{arm}.tcp_pose", 9) for arm in ARMS) + tuple((f"{arm}.gate", 1) for arm in ARMS)
FEEDBACK_DIM = sum(size for _, size in FEEDBACK)


def feedback_slices() -> dict[str, slice]:
    """{field: its columns of e_t}."""
    out, offset = {}, 0
    for name, size in FEEDBACK:
        out[name] = slice(offset, offset + size)
        offset += size
    return out
