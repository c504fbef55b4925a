"""The fast reflex (paper Eq. 4-7) as a Drake system: one GRU step per periodic discrete update."""

from __future__ import annotations

import numpy as np
import torch
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem, ValueProducer

from unireflex_drake.kernels.reflex_step import ReflexStepWeights, reflex_step
from unireflex_drake.networks.reflex_gru import REFLEX_OUTPUT_DIM, REFLEX_SLICES, ReflexGRU

_STEP, _LAST_COUNT = 0, 1  # entries of the "meta" discrete state group


class GruReflex(LeafSystem):
    """Wraps a frozen ``ReflexGRU``; its hidden state h, step counter and outputs are discrete state.

    .. pydrake_system::

        name: GruReflex
        input_ports:
        - z
        - chunk_count
        - feedback
        - pose
        output_ports:
        - left.delta_x
        - left.F_ref
        - left.Phi_K
        - right.delta_x
        - right.F_ref
        - right.Phi_K
        - hidden_state

    Sizes: z (T_slow·H, row-major from (T_slow, H)), chunk_count (1), feedback (F: the layout
    ``networks.reflex_feedback.FEEDBACK``), pose (P = 18, both arms' TCP pose), delta_x (3: the
    Phase II target's offset from the chunk's pose target, world frame), F_ref (3), Phi_K (3),
    hidden_state (hidden_dim).

    Each update at t = k·period reads the inputs at t. When chunk_count differs from the value
    seen last time, h_prev = initial_hidden(z, pose) and the fast step counter restarts at 0
    (the stored count starts at −1, so the first update always initialises h). Then
    (out, h) = network.step(z, feedback, step, h_prev) is stored — computed by the compiled
    ``kernels.reflex_step`` (float32, equal to the torch step to ~1e-6) on the chunk's tables
    (``ReflexGRU.chunk_tables``), a cache entry of the ``z`` input: computed once per chunk. Outputs read the stored values,
    so under Drake's semantics a consumer's event at the same tick sees the previous step's
    output (one period of delay), and a chunk activated at t_a is picked up at the first tick
    strictly after t_a. Before the first update (t = 0, before the tick at t = 0 is processed)
    every output is zero: Δx = 0, F_ref = 0 and Phi_K = 0.
    """

    def __init__(self, network: ReflexGRU, period: float = 0.01):
        super().__init__()
        if not isinstance(network, ReflexGRU):
            raise TypeError(f"network must be a ReflexGRU, got {type(network).__name__}")
        if not (np.isfinite(period) and period > 0):
            raise ValueError(f"period must be finite and > 0, got {period}")
        self.set_name("gru_reflex")
        self._net = network.eval()
        self._dtype = next(network.parameters()).dtype
        self._np_dtype = {torch.float16: np.float16, torch.float32: np.float32,
                          torch.float64: np.float64}.get(self._dtype)
        self._T, self._H, self._hidden = network.horizon, network.latent_dim, network.hidden_dim
        self.period = float(period)

        self._ports = {
            "z": self.DeclareVectorInputPort("z", self._T * self._H),
            "chunk_count": self.DeclareVectorInputPort("chunk_count", 1),
            "feedback": self.DeclareVectorInputPort("feedback", network.feedback_dim),
            "pose": self.DeclareVectorInputPort("pose", network.pose_dim),
        }
        self._h = self.DeclareDiscreteState(self._hidden)
        self._meta = self.DeclareDiscreteState(np.array([0.0, -1.0]))  # [step, last chunk_count]
        # Each output in a group of its own, read by a state output port: the VICs read them at
        # every plant step, where a Python calc would run again after every GRU step.
        self._outputs = []  # (group, slice of the network's output)
        for arm, fields in REFLEX_SLICES.items():
            for field, sl in fields.items():
                group = self.DeclareDiscreteState(sl.stop - sl.start)
                self.DeclareStateOutputPort(f"{arm}.{field}", group)
                self._outputs.append((group, sl))
        self.DeclareVectorOutputPort(
            "hidden_state", self._hidden,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._h).value()),
            {self.discrete_state_ticket(self._h)})
        self._weights = ReflexStepWeights(**network.step_weights())
        self._tables = self.DeclareCacheEntry(
            "the chunk's tables of the compiled step",
            ValueProducer(allocate=lambda: AbstractValue.Make(None), calc=self._calc_tables),
            {self._ports["z"].ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._on_step)

    def SetOutputs(self, context: Context, outputs: np.ndarray) -> None:
        """Sets the held outputs (REFLEX_OUTPUT_DIM,) in `context`, in the network's output
        layout (``networks.reflex_gru.REFLEX_SLICES``) — as if the last step had emitted them
        (e.g. to check the wiring downstream of the reflex)."""
        outputs = np.asarray(outputs, float)
        if outputs.shape != (REFLEX_OUTPUT_DIM,) or not np.isfinite(outputs).all():
            raise ValueError(f"outputs must be {REFLEX_OUTPUT_DIM} finite values, got shape "
                             f"{outputs.shape}")
        for group, sl in self._outputs:
            context.get_mutable_discrete_state(group).SetFromVector(outputs[sl])

    def _input(self, context: Context, name: str) -> np.ndarray:
        v = self._ports[name].Eval(context)
        if not np.isfinite(v).all():
            bad = np.flatnonzero(~np.isfinite(v))
            raise RuntimeError(f"{self.get_name()}: input port '{name}' has non-finite entries at "
                               f"indices {bad.tolist()[:10]} (t={context.get_time()})")
        return v

    def _calc_tables(self, context: Context, value: AbstractValue) -> None:
        with torch.inference_mode():
            z = torch.from_numpy(np.array(self._input(context, "z"), np.float32)).view(
                1, self._T, self._H)
            value.set_value(self._net.chunk_tables(z.to(self._dtype)))

    def _tensor(self, x: np.ndarray, *shape: int) -> torch.Tensor:
        """A new tensor of the network's dtype and `shape` (Drake's arrays are read-only).

        numpy casts and reshapes, so torch makes one op: right after a plant step each torch op
        costs ~15-30 µs (its dispatcher is out of cache); this halved the conversions (~150 →
        ~75 µs per update)."""
        if self._np_dtype is None:  # e.g. bfloat16, which numpy lacks
            return torch.tensor(x, dtype=self._dtype).view(*shape)
        return torch.from_numpy(np.array(x, self._np_dtype).reshape(shape))

    def _numpy(self, x: torch.Tensor) -> np.ndarray:
        """(n,) numpy of a (1, n) network output; Drake casts it to float64 when storing it."""
        return (x.numpy() if self._np_dtype is not None else x.to(torch.float64).numpy())[0]

    def _on_step(self, context: Context, state: DiscreteValues):
        step, last_count = context.get_discrete_state(self._meta).value()
        count = self._input(context, "chunk_count")[0]
        feedback = self._input(context, "feedback")
        G, D = self._tables.Eval(context)
        if count != last_count:
            with torch.inference_mode():
                z = self._tensor(self._input(context, "z"), 1, self._T, self._H)  # (1, T, H)
                pose = self._tensor(self._input(context, "pose"), 1, -1)  # (1, P)
                h_prev, step = self._numpy(self._net.initial_hidden(z, pose)), 0
        else:
            self._input(context, "pose")  # checked every step, as every input
            h_prev = context.get_discrete_state(self._h).get_value()
        out = np.empty(REFLEX_OUTPUT_DIM)
        reflex_step(self._weights, G, D, feedback, int(step), h_prev, out,
                    state.get_mutable_vector(self._h).get_mutable_value())
        for group, sl in self._outputs:
            state.set_value(group, out[sl])
        state.set_value(self._meta, np.array([step + 1.0, count]))
