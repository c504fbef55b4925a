"""The last n samples of a force signal, Δ apart, for a force-aware slow policy's observation."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem


def force_history(signal: np.ndarray, history: int, step: int) -> np.ndarray:
    """(N, C) signal sampled every fast sample -> (N, history·C): at sample t, [s(t −
    (history−1)·step), …, s(t − step), s(t)], oldest first; before the start the first sample
    repeats (what ``ForceHistory`` outputs at t, in a log with `step` samples per Δ)."""
    signal = np.asarray(signal)
    if signal.ndim != 2 or history < 1 or step < 1:
        raise ValueError(f"need a (N, C) signal, history >= 1 and step >= 1; got shape "
                         f"{signal.shape}, {history}, {step}")
    lags = step * np.arange(history - 1, -1, -1)  # (history,) oldest first
    idx = np.maximum(np.arange(len(signal))[:, None] - lags, 0)  # (N, history)
    return signal[idx].reshape(len(signal), -1)


class ForceHistory(LeafSystem):
    """Samples `signal` every `period` and outputs its last `history` samples, oldest first,
    the newest being the input now.

    .. pydrake_system::

        name: ForceHistory
        input_ports:
        - signal
        output_ports:
        - history

    signal (C), history (history·C) = [s(t − (n−1)·Δ), …, s(t − Δ), s(t)] at t = k·Δ (between
    samples, the stored ones are those of the last k·Δ). State: the n − 1 stored samples and how
    many have been taken; slots older than the first sample repeat it (or, before any, the
    input), as ``force_history`` does on a log. Direct feedthrough from the input.
    """

    def __init__(self, channels: int, history: int, period: float, name: str = "force_history"):
        super().__init__()
        if int(channels) < 1 or int(history) < 1 or not (np.isfinite(period) and period > 0):
            raise ValueError(f"need channels >= 1, history >= 1 and a finite period > 0; got "
                             f"{channels}, {history}, {period}")
        self.set_name(name)
        self._C, self._n = int(channels), int(history)
        self._input = self.DeclareVectorInputPort("signal", self._C)
        self._stored = self.DeclareDiscreteState(max(self._n - 1, 1) * self._C + 1)  # [..., count]
        self.DeclareVectorOutputPort("history", self._n * self._C, self._calc,
                                     {self._input.ticket(), self.discrete_state_ticket(self._stored)})
        if self._n > 1:
            self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._shift)

    def _calc(self, context: Context, output: BasicVector) -> None:
        now = self._input.Eval(context)
        if self._n == 1:
            output.SetFromVector(now)
            return
        state = context.get_discrete_state(self._stored).value()
        stored = state[:-1].reshape(self._n - 1, self._C)  # oldest first
        count = int(min(state[-1], self._n - 1))
        first = stored[-count] if count else now  # the oldest sample taken
        slots = np.vstack([np.tile(first, (self._n - 1 - count, 1)), stored[self._n - 1 - count:], now])
        output.SetFromVector(slots.reshape(-1))

    def _shift(self, context: Context, state: DiscreteValues) -> None:
        old = context.get_discrete_state(self._stored).value()
        stored = old[:-1].reshape(self._n - 1, self._C)
        new = np.vstack([stored[1:], self._input.Eval(context)])
        state.set_value(self._stored, np.concatenate([new.reshape(-1), [old[-1] + 1]]))
