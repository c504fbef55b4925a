"""ChunkPolicy with an injected inference overrun: one chunk takes effect late, or never.

The slow policy's chunk k is sampled at k·P and normally takes effect at k·P + L. An overrun
(``faults.policy_overrun``) delays that to k·P + L + delay ("late"), or drops it ("missing").
Meanwhile the previous chunk keeps running: ChunkPolicy's index counts on from that chunk's
activation and holds its last action (T_slow − 1) if it runs out. The GRU sees chunk_count
change only when the late chunk arrives. ``overrun_log`` = [skipped at, activated at]
(−1 where it did not happen).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Context, DiscreteValues

from .chunk_policy import ChunkPolicy
from .faults import PolicyOverrunConfig


class OverrunChunkPolicy(ChunkPolicy):
    """``ChunkPolicy`` (same ports, plus ``overrun_log`` (2)) whose chunk ``config.chunk`` is
    late by ``config.delay`` or missing. Needs latency > 0 and latency + delay < the chunk
    period (so the late chunk lands before the next is sampled)."""

    def __init__(self, backbone, action_period: float, execute_steps: int, latency: float,
                 seed: int, task, config: PolicyOverrunConfig, interpolation: str = "linear",
                 action_clock: str = "sample", blend_time: float = 0.0):
        if config.mode not in ("late", "missing"):
            raise ValueError(f"faults.policy_overrun.mode = {config.mode!r}; expected 'late' or "
                             "'missing' for an OverrunChunkPolicy")
        if not latency > 0:
            raise ValueError(f"faults.policy_overrun needs controllers.policy.latency > 0 (a chunk "
                             f"that takes effect when sampled cannot be late), got {latency}")
        period = execute_steps * action_period
        if config.mode == "late" and not latency + config.delay < period - 1e-9:
            raise ValueError(f"faults.policy_overrun.delay = {config.delay} s: latency + delay = "
                             f"{latency + config.delay:g} s must stay below the chunk period "
                             f"{period:g} s")
        super().__init__(backbone, action_period, execute_steps, latency, seed=seed, task=task,
                         interpolation=interpolation, action_clock=action_clock,
                         blend_time=blend_time)
        self._overrun = config
        self._log = self.DeclareDiscreteState(np.array([-1.0, -1.0]))
        self.DeclareVectorOutputPort(
            "overrun_log", 2, lambda c, o: o.SetFromVector(c.get_discrete_state(self._log).value()),
            {self.discrete_state_ticket(self._log)})
        if config.mode == "late":
            self.DeclarePeriodicDiscreteUpdateEvent(period, period + latency + config.delay,
                                                    self._on_late_promote)

    def _pending_index(self, context: Context) -> int:
        return self._samples_taken(context) - 1

    def _on_promote(self, context: Context, state: DiscreteValues):
        if self._pending_index(context) == self._overrun.chunk:  # the overrun: not ready yet
            state.get_mutable_vector(self._log).SetAtIndex(0, context.get_time())
            return
        super()._on_promote(context, state)

    def _on_late_promote(self, context: Context, state: DiscreteValues):
        log = context.get_discrete_state(self._log).value()
        if self._pending_index(context) == self._overrun.chunk and log[0] >= 0 and log[1] < 0:
            super()._on_promote(context, state)
            state.get_mutable_vector(self._log).SetAtIndex(1, context.get_time())
