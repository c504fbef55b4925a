"""The frozen slow policy as a Drake system: samples action chunks at the chunk rate, with latency."""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from unireflex_drake.networks.chunk_backbone import (
    ACTION_DIM, LEFT_GRIPPER, LEFT_POSE, RIGHT_GRIPPER, RIGHT_POSE, ChunkBackbone)
from unireflex_drake.kernels import rotations
from unireflex_drake.pose import rotation_from_6d

INTERPOLATIONS = ("linear", "hold")
ACTION_CLOCKS = ("activation", "sample")

_EPS = 1e-9  # guards floor() against round-off when t - t_active is a whole number of periods
# Entries of the "meta" discrete state group: the time action 0 of the active chunk is for (its
# activation or its sampling time, by the action clock), chunks activated, chunks sampled, and
# the sampling time of the pending chunk, and for the blend the previous chunk's t_0 and the time
# the active chunk took effect.
_T_ACTIVE, _CHUNK_COUNT, _SAMPLES, _T_PENDING, _T_PREVIOUS, _T_SWITCH = 0, 1, 2, 3, 4, 5
_META = 6


def _torch_dtype(backbone) -> torch.dtype:
    """The observation dtype: backbone.dtype if declared, else its first parameter's, else float32."""
    if isinstance(getattr(backbone, "dtype", None), torch.dtype):
        return backbone.dtype
    params = list(backbone.parameters()) if isinstance(backbone, torch.nn.Module) else []
    return params[0].dtype if params else torch.float32


def _generator(seed: int, chunk_index: int) -> torch.Generator:
    """A generator seeded from (seed, chunk index), so each chunk's sample is reproducible."""
    state = np.random.SeedSequence([seed, chunk_index]).generate_state(2)
    return torch.Generator().manual_seed(int(state[0]) << 31 ^ int(state[1]))


class ChunkPolicy(LeafSystem):
    """Wraps a frozen ``ChunkBackbone``; holds the active chunk and its latent z as discrete state.

    .. pydrake_system::

        name: ChunkPolicy
        input_ports:
        - observation
        output_ports:
        - left.pose_target
        - left.gripper_target
        - right.pose_target
        - right.gripper_target
        - pose_targets
        - z
        - step_in_chunk
        - chunk_count

    Sizes: observation (obs_dim), pose targets (9), gripper targets (1), pose_targets (18: left,
    right; what the diagram splits in C++, one Python call per step for both arms), z
    (T_slow·H, row-major from (T_slow, H)), step_in_chunk (1), chunk_count (1).

    Timing, with chunk period P = execute_steps·action_period and latency L:

    - initialization: the first chunk is sampled from the initial observation and is active from
      the initial time (chunk_count = 1).
    - at t = k·P (k ≥ 1) a chunk is sampled from the observation into a *pending* slot; at
      t = k·P + L it becomes active (t_active recorded, chunk_count incremented). Under Drake's
      semantics the new value is seen by events strictly after that time.
    - L == 0: the sampling event writes straight into the active slot. (Drake's events at one time
      all read the pre-update state, so a separate promotion at k·P would only see the pending
      chunk one period later.)
    - the applied action is index k = floor((t − t_0)/action_period + 1e-9), t_0 set by
      `action_clock`:
      - "activation": t_0 = the activation time k·P + L. No action is skipped for the latency,
        so each new chunk starts L behind the time its actions were trained for (action j is
        the master pose j action periods after the observation): the pose target steps back by
        the motion of L at every chunk boundary, and the policy runs P/(P − L) slower than
        its demonstrations.
      - "sample": t_0 = the sampling time k·P, so the action applied at t is the one the
        backbone predicted for t; at activation the chunk starts L/action_period actions in
        (the stale ones are skipped, as a real-time executor drops actions whose time is
        past) and continues the previous chunk's timeline.
      It is held at T_slow − 1 when the chunk runs out: the first chunk when execute_steps +
      L/action_period > T_slow under "activation"; every chunk then under "sample".
    - `blend_time` τ > 0: for τ after a chunk takes effect the pose targets cross-fade from the
      previous chunk's (still on its own clock, its last action held if it runs out) to the new
      one's, w = smoothstep((t − t_switch)/τ), position on the line and rotation by slerp, so
      that two independently sampled chunks that disagree by centimetres do not step the
      target at the switch (a two-chunk version of ACT's temporal ensembling). The gripper
      targets switch at once. Needs valid 6-D rotations (checked at sampling).
    - ``interpolation="linear"`` (default): the pose targets run through the chunk's waypoints,
      from action k at t_active + k·action_period to action k + 1 one period later (position on
      the line, rotation by slerp), as the demonstrations' continuous master did; the gripper
      targets hold action k. ``"hold"``: every target holds action k (a zero-order hold, which
      steps the pose target at each action). Linear needs valid 6-D rotations in every action.

    Before initialization every output is zero and chunk_count is 0. The backbone is put in eval
    mode and called under ``torch.inference_mode`` with a (1, obs_dim) tensor of ``backbone.dtype``
    if declared, else its parameters' dtype, else float32, and ``task`` (the task index of a
    task-conditioned backbone; None for one that is not); it must keep no changing state itself.
    """

    def __init__(self, backbone: ChunkBackbone, action_period: float = 0.1, execute_steps: int = 8,
                 latency: float = 0.1, seed: int = 0, task: int | None = None,
                 interpolation: str = "linear", action_clock: str = "sample",
                 blend_time: float = 0.0):
        super().__init__()
        if not isinstance(backbone, ChunkBackbone):
            raise TypeError(f"backbone {type(backbone).__name__} does not satisfy ChunkBackbone")
        T, A, H = int(backbone.horizon), int(backbone.action_dim), int(backbone.latent_dim)
        if A != ACTION_DIM:
            raise ValueError(f"backbone.action_dim is {A}, expected {ACTION_DIM} (see chunk_backbone.py)")
        if not (np.isfinite(action_period) and action_period > 0):
            raise ValueError(f"action_period must be finite and > 0, got {action_period}")
        if not (int(execute_steps) == execute_steps and 1 <= execute_steps <= T):
            raise ValueError(f"execute_steps must be an integer in [1, horizon={T}], got {execute_steps}")
        chunk_period = int(execute_steps) * float(action_period)
        if not (np.isfinite(latency) and 0 <= latency < chunk_period):
            raise ValueError(f"latency must be in [0, chunk period = execute_steps·action_period = "
                             f"{chunk_period:g}), got {latency}")
        if interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")
        if action_clock not in ACTION_CLOCKS:
            raise ValueError(f"action_clock must be one of {ACTION_CLOCKS}, got {action_clock!r}")
        if not (np.isfinite(blend_time) and 0 <= blend_time < chunk_period):
            raise ValueError(f"blend_time (controllers.policy.blend_time) must be in [0, chunk "
                             f"period = {chunk_period:g}) s, got {blend_time}")
        self.set_name("chunk_policy")
        if isinstance(backbone, torch.nn.Module):
            backbone.eval()
        self._backbone = backbone
        self._T, self._A, self._H, self._obs_dim = T, A, H, int(backbone.obs_dim)
        self._dtype = _torch_dtype(backbone)
        self._action_period, self._latency, self._seed = float(action_period), float(latency), int(seed)
        self.interpolation = interpolation  # "linear" or "hold" (class docstring)
        self.action_clock = action_clock  # "activation" or "sample" (class docstring)
        self.blend_time = float(blend_time)  # [s] the cross-fade after a switch (class docstring)
        self._task = None if task is None else torch.tensor([int(task)])  # (1,) int64
        self.chunk_period = chunk_period

        self._active = self.DeclareDiscreteState(T * A)  # (T·A,) row-major chunk
        self._pending = self.DeclareDiscreteState(T * A)
        self._z_active = self.DeclareDiscreteState(T * H)  # (T·H,) row-major z
        self._z_pending = self.DeclareDiscreteState(T * H)
        self._previous = self.DeclareDiscreteState(T * A)  # the chunk before the active one
        self._meta = self.DeclareDiscreteState(_META)  # see _T_ACTIVE … _T_SWITCH
        self._obs_port = self.DeclareVectorInputPort("observation", self._obs_dim)

        tickets = {self.time_ticket(), self.discrete_state_ticket(self._active),
                   self.discrete_state_ticket(self._previous), self.discrete_state_ticket(self._meta)}
        for name, sl in [("left.pose_target", LEFT_POSE), ("left.gripper_target", LEFT_GRIPPER),
                         ("right.pose_target", RIGHT_POSE), ("right.gripper_target", RIGHT_GRIPPER)]:
            if name.endswith("pose_target"):
                calc = lambda c, out, sl=sl: out.SetFromVector(self._pose(c, sl))
            else:
                calc = lambda c, out, sl=sl: out.SetFromVector(self._action(c)[sl])
            self.DeclareVectorOutputPort(name, sl.stop - sl.start, calc, tickets)
        self.DeclareVectorOutputPort("pose_targets", 2 * LEFT_POSE.stop, self._calc_pose_targets,
                                     tickets)
        self.DeclareVectorOutputPort(
            "z", T * H, lambda c, out: out.SetFromVector(c.get_discrete_state(self._z_active).value()),
            {self.discrete_state_ticket(self._z_active)})
        self.DeclareVectorOutputPort(
            "step_in_chunk", 1, lambda c, out: out.SetAtIndex(0, self._index(c)),
            {self.time_ticket(), self.discrete_state_ticket(self._meta)})
        self.DeclareVectorOutputPort(
            "chunk_count", 1,
            lambda c, out: out.SetAtIndex(0, c.get_discrete_state(self._meta).value()[_CHUNK_COUNT]),
            {self.discrete_state_ticket(self._meta)})

        self._declare_events()

    def _declare_events(self) -> None:
        """The initialization, sampling and (L > 0) promotion events (class docstring)."""
        self.DeclareInitializationDiscreteUpdateEvent(self._on_initialize)
        chunk_period = self.chunk_period
        if self._latency == 0:
            self.DeclarePeriodicDiscreteUpdateEvent(chunk_period, chunk_period, self._on_sample_active)
        else:
            self.DeclarePeriodicDiscreteUpdateEvent(chunk_period, chunk_period, self._on_sample_pending)
            self.DeclarePeriodicDiscreteUpdateEvent(chunk_period, chunk_period + self._latency,
                                                    self._on_promote)

    # ---- outputs ------------------------------------------------------------------------------
    # These run at every plant step (the pose targets depend on time): Python scalars, no numpy
    # scalars (~12 instead of ~16 µs per pose target right after a plant step).
    def _index_and_fraction(self, context: Context, which: int = _T_ACTIVE) -> tuple[int, float]:
        """(k, s): the action k applied now and the fraction s ∈ [0, 1) of its period gone
        (s = 0 while the last action is held), of the active chunk (or with `which` =
        _T_PREVIOUS, of the previous one on its own clock)."""
        t_0 = context.get_discrete_state(self._meta).GetAtIndex(which)
        periods = (context.get_time() - t_0) / self._action_period
        k = math.floor(periods + _EPS)
        if k >= self._T - 1:
            return self._T - 1, 0.0
        k = max(k, 0)
        return k, min(max(periods - k, 0.0), 1.0)

    def _index(self, context: Context) -> int:
        return self._index_and_fraction(context)[0]

    def _action(self, context: Context) -> np.ndarray:
        """(A,) action of the active chunk applied now."""
        k = self._index(context)
        return context.get_discrete_state(self._active).value()[k * self._A:(k + 1) * self._A]

    def _blend_weight(self, context: Context) -> float:
        """The new chunk's share of the pose targets: smoothstep((t − t_switch)/blend_time)
        after a switch (1 without a blend, and for the first chunk)."""
        if self.blend_time == 0.0:
            return 1.0
        meta = context.get_discrete_state(self._meta)
        if meta.GetAtIndex(_CHUNK_COUNT) < 2:
            return 1.0
        u = (context.get_time() - meta.GetAtIndex(_T_SWITCH)) / self.blend_time
        return 1.0 if u >= 1.0 else (0.0 if u <= 0.0 else u * u * (3.0 - 2.0 * u))

    def _pose(self, context: Context, sl: slice) -> np.ndarray:
        """(9,) pose target of the arm whose action slice is `sl`: action k, or with linear
        interpolation the way from action k to k + 1; during a blend, the cross-fade from the
        previous chunk's."""
        targets = np.empty(2 * LEFT_POSE.stop)
        self._write_pose_targets(context, targets)
        at = 0 if sl == LEFT_POSE else 9
        return targets[at:at + 9]

    def _calc_pose_targets(self, context: Context, output) -> None:
        self._write_pose_targets(context, output.get_mutable_value())

    def _write_pose_targets(self, context: Context, out: np.ndarray) -> None:
        k, s = self._index_and_fraction(context)
        linear = self.interpolation == "linear"
        _pose_targets(context.get_discrete_state(self._active).get_value(), k, s, self._A, linear, out)
        w = self._blend_weight(context)
        if w < 1.0:
            k, s = self._index_and_fraction(context, _T_PREVIOUS)
            _blend_from(context.get_discrete_state(self._previous).get_value(), k, s, self._A,
                        linear, w, out)

    # ---- sampling -----------------------------------------------------------------------------
    def _observation(self, context: Context) -> torch.Tensor:
        """The observation now as the backbone takes it, (1, obs_dim); non-finite entries raise."""
        obs = self._obs_port.Eval(context)
        bad = np.flatnonzero(~np.isfinite(obs))
        if bad.size:
            raise RuntimeError(f"{self.get_name()}: input port 'observation' has non-finite entries "
                               f"at indices {bad.tolist()}: {obs[bad].tolist()} (t={context.get_time()})")
        return torch.as_tensor(obs, dtype=self._dtype).unsqueeze(0)

    def _sample(self, context: Context, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Chunk number ``index`` from the current observation -> (chunk (T·A,), z (T·H,))."""
        obs_t = self._observation(context)
        with torch.inference_mode():
            actions, z = self._backbone.sample_chunk(obs_t, _generator(self._seed, index),
                                                     task=self._task)
        return self._checked(actions, z, index, context.get_time())

    def _checked(self, actions: torch.Tensor, z: torch.Tensor, index: int,
                 t: float) -> tuple[np.ndarray, np.ndarray]:
        """The backbone's (1, T, A) actions and (1, T, H) z of chunk ``index``, checked (shapes,
        finite, rotations) -> flat (T·A,), (T·H,) float64."""
        for name, x, shape in [("actions", actions, (1, self._T, self._A)),
                               ("z", z, (1, self._T, self._H))]:
            if tuple(x.shape) != shape:
                raise RuntimeError(f"backbone returned {name} of shape {tuple(x.shape)}, expected {shape}")
        actions = actions.detach().to(torch.float64).numpy().reshape(-1)  # (T·A,)
        z = z.detach().to(torch.float64).numpy().reshape(-1)  # (T·H,)
        for name, x in [("actions", actions), ("z", z)]:
            if not np.isfinite(x).all():
                raise RuntimeError(f"backbone returned non-finite {name} for chunk {index} (t={t})")
        if self.interpolation == "linear" or self.blend_time > 0:
            self._check_rotations(actions.reshape(self._T, self._A), index, t)
        return actions, z

    def _check_rotations(self, actions: np.ndarray, index: int, t: float) -> None:
        """Linear interpolation slerps between the actions' rotations: each must be valid."""
        for arm, sl in (("left", LEFT_POSE), ("right", RIGHT_POSE)):
            for step, pose in enumerate(actions[:, sl]):
                try:
                    rotation_from_6d(pose[3:])
                except ValueError as error:
                    raise RuntimeError(
                        f"backbone returned a degenerate {arm} rotation at step {step} of chunk "
                        f"{index} (t={t}): {error}; interpolation='linear' slerps between the "
                        f"actions' rotations ('hold' passes them to the controller as they "
                        f"are)") from None

    def _activate(self, context: Context, state: DiscreteValues, chunk: np.ndarray, z: np.ndarray,
                  sampled_at: float | None = None):
        """Makes (chunk, z) the active chunk now; `sampled_at`: when it was sampled (None: now)."""
        old = context.get_discrete_state()
        old_meta = old.get_vector(self._meta)
        state.set_value(self._previous, old.get_vector(self._active).value())
        state.set_value(self._active, chunk)
        state.set_value(self._z_active, z)
        meta = state.get_mutable_vector(self._meta)
        now = context.get_time()
        meta.SetAtIndex(_T_PREVIOUS, old_meta.GetAtIndex(_T_ACTIVE))
        meta.SetAtIndex(_T_SWITCH, now)
        meta.SetAtIndex(_T_ACTIVE, now if self.action_clock == "activation" or sampled_at is None
                        else sampled_at)
        meta.SetAtIndex(_CHUNK_COUNT, old_meta.GetAtIndex(_CHUNK_COUNT) + 1)

    def _samples_taken(self, context: Context) -> int:
        return int(context.get_discrete_state(self._meta).value()[_SAMPLES])

    def _on_initialize(self, context: Context, state: DiscreteValues):
        chunk, z = self._sample(context, 0)
        state.set_value(self._active, chunk)
        state.set_value(self._z_active, z)
        now = context.get_time()
        state.set_value(self._previous, chunk)
        state.get_mutable_vector(self._meta).SetFromVector([now, 1.0, 1.0, now, now, now])

    def _on_sample_active(self, context: Context, state: DiscreteValues):
        index = self._samples_taken(context)
        chunk, z = self._sample(context, index)
        self._activate(context, state, chunk, z)
        state.get_mutable_vector(self._meta).SetAtIndex(_SAMPLES, index + 1)

    def _on_sample_pending(self, context: Context, state: DiscreteValues):
        index = self._samples_taken(context)
        chunk, z = self._sample(context, index)
        state.set_value(self._pending, chunk)
        state.set_value(self._z_pending, z)
        state.get_mutable_vector(self._meta).SetAtIndex(_SAMPLES, index + 1)
        state.get_mutable_vector(self._meta).SetAtIndex(_T_PENDING, context.get_time())

    def _on_promote(self, context: Context, state: DiscreteValues):
        xd = context.get_discrete_state()
        self._activate(context, state, xd.get_vector(self._pending).value(),
                       xd.get_vector(self._z_pending).value(),
                       xd.get_vector(self._meta).GetAtIndex(_T_PENDING))


@njit(cache=True)
def _pose_targets(chunk, k, s, A, linear, out):
    """Writes both arms' pose targets (18: left, right) into `out`: action k of the flat chunk
    (T·A,), or with `linear` the fraction s of the way to action k + 1 (``interpolate_pose``;
    the chunk's rotations were checked when it was sampled)."""
    for start, at in ((LEFT_POSE.start, 0), (RIGHT_POSE.start, 9)):
        a = chunk[k * A + start:k * A + start + 9]
        if s == 0.0 or not linear:
            out[at:at + 9] = a
        else:
            rotations.interpolate_pose(a, chunk[(k + 1) * A + start:(k + 1) * A + start + 9], s,
                                       out[at:at + 9])


@njit(cache=True)
def _blend_from(previous, k, s, A, linear, w, out):
    """Replaces both arms' pose targets in `out` (18) by the fraction w of the way from the
    previous chunk's (action k, fraction s: ``_pose_targets``) to them."""
    old = np.empty(18)
    _pose_targets(previous, k, s, A, linear, old)
    new = out.copy()
    for at in (0, 9):
        rotations.interpolate_pose(old[at:at + 9], new[at:at + 9], w, out[at:at + 9])
