"""The RDP-style baseline's policy: slow latent chunks, each next waypoint decoded with the wrench
of the moment (``networks.reactive_diffusion``)."""

from __future__ import annotations

import math

import numpy as np
import torch
from pydrake.systems.framework import Context, DiscreteValues

from unireflex_drake.networks.reactive_diffusion import WRENCH

from .chunk_policy import _CHUNK_COUNT, _EPS, _SAMPLES, _T_ACTIVE, _T_PENDING, ChunkPolicy, _generator


class ReactiveChunkPolicy(ChunkPolicy):
    """``ChunkPolicy`` (same ports and timing) for a ``ReactiveDiffusionBackbone``: the slow
    policy samples a latent chunk ℓ at the chunk rate; the fast GRU decoder turns it into
    waypoints one action period at a time, each from the wrench measured then (the
    observation's last 12 entries).

    - at a sampling time the latent is drawn, the whole chunk decoded open loop (the wrench
      held; ``sample_chunk``'s chunk) and its decoder inputs u kept with it;
    - at every action boundary (t = n·action_period, and at initialization) the active chunk's
      decoder is brought up to waypoint k + 1, k the action applied from now: the waypoint the
      pose target now moves toward is decoded with the wrench now, the one at k is never
      changed while the arm is heading to it. With latency L = action_period (the default)
      and ``action_clock="activation"``, waypoint j is decoded j action periods after its
      observation, as in training; under ``"sample"`` (ChunkPolicy's default) the chunk starts
      one action in, so waypoint j is decoded one period earlier, with the wrench measured
      (j − 1) periods after the observation. That is kept on purpose: the pose target heads
      for waypoint j from one period before its time, so the wrench of waypoint j's own time
      (training's input) is not yet measured when it must be known (the RDP-style rows of
      ``docs/results/baselines_current_50/`` are measured under it).

    State (besides ChunkPolicy's): the decoder inputs u (T·H) of the active and the pending
    chunk, and the last waypoint decoded. z is the decoder's W_out input as decoded so far —
    y_j, which is also the GRU's state after waypoint j, so the next step starts from it. The
    latency must be a whole number of action periods (one event then does the sampling, the
    promotion and the decoding of a boundary in that order).
    """

    def __init__(self, backbone, action_period: float = 0.1, execute_steps: int = 8,
                 latency: float = 0.1, seed: int = 0, task: int | None = None,
                 interpolation: str = "linear", action_clock: str = "sample",
                 blend_time: float = 0.0):
        if not (callable(getattr(backbone, "decode", None))
                and callable(getattr(backbone, "sample_latent", None))):
            raise TypeError(f"backbone {type(backbone).__name__} has no fast decoder (a "
                            "networks.reactive_diffusion.ReactiveDiffusionBackbone has)")
        steps = latency / action_period
        if abs(steps - round(steps)) > 1e-9:
            raise ValueError(f"latency {latency} s must be a whole number of action periods "
                             f"({action_period} s) for the fast decoder's boundaries")
        self._latency_steps = int(round(steps))
        self._execute_steps = int(execute_steps)
        super().__init__(backbone, action_period, execute_steps, latency, seed=seed, task=task,
                         interpolation=interpolation, action_clock=action_clock,
                         blend_time=blend_time)
        T, H = self._T, self._H
        self._u = {slot: self.DeclareDiscreteState(T * H) for slot in ("active", "pending")}
        self._decoded = self.DeclareDiscreteState(1)  # the last waypoint decoded (active chunk)

    def _declare_events(self) -> None:
        self.DeclareInitializationDiscreteUpdateEvent(self._on_initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self._action_period, self._action_period,
                                                self._on_boundary)

    # ---- the slow step ------------------------------------------------------------------------
    def _sample_latent(self, context: Context, index: int):
        """Chunk ``index``, decoded open loop: (chunk (T·A,), z (T·H,), u (T·H,))."""
        obs = self._observation(context)  # (1, obs_dim)
        with torch.inference_mode():
            latent = self._backbone.sample_latent(obs, _generator(self._seed, index), task=self._task)
            u = self._backbone.decoder_inputs(latent)  # (1, T, H)
            actions, y = self._backbone.decode(u, obs[:, None, -WRENCH:].expand(-1, self._T, -1))
        chunk, z = self._checked(actions, y, index, context.get_time())
        return chunk, z, u.to(torch.float64).numpy().reshape(-1)

    def _activate_decoded(self, context: Context, state: DiscreteValues, chunk, z, u,
                          sampled_at: float | None = None) -> None:
        """ChunkPolicy's activation, plus the chunk's decoder inputs; waypoint 0 is decoded."""
        self._activate(context, state, chunk, z, sampled_at)
        state.set_value(self._u["active"], u)
        state.set_value(self._decoded, [0.0])

    def _on_initialize(self, context: Context, state: DiscreteValues):
        self._activate_decoded(context, state, *self._sample_latent(context, 0))
        state.get_mutable_vector(self._meta).SetAtIndex(_SAMPLES, 1.0)
        self._decode_ahead(context, state)

    def _on_boundary(self, context: Context, state: DiscreteValues):
        n = round(context.get_time() / self._action_period)  # the boundary's number
        E, m = self._execute_steps, self._latency_steps
        if n % E == 0:  # a sampling time k·P
            index = self._samples_taken(context)
            chunk, z, u = self._sample_latent(context, index)
            if m == 0:
                self._activate_decoded(context, state, chunk, z, u)
            else:
                state.set_value(self._pending, chunk)
                state.set_value(self._z_pending, z)
                state.set_value(self._u["pending"], u)
                state.get_mutable_vector(self._meta).SetAtIndex(_T_PENDING, context.get_time())
            state.get_mutable_vector(self._meta).SetAtIndex(_SAMPLES, index + 1)
        elif n > E and n % E == m:  # k·P + L: the pending chunk takes effect
            xd = context.get_discrete_state()
            self._activate_decoded(context, state, xd.get_vector(self._pending).value(),
                                   xd.get_vector(self._z_pending).value(),
                                   xd.get_vector(self._u["pending"]).value(),
                                   xd.get_vector(self._meta).GetAtIndex(_T_PENDING))
        self._decode_ahead(context, state)

    # ---- the fast step ------------------------------------------------------------------------
    def _decode_ahead(self, context: Context, state: DiscreteValues) -> None:
        """Decodes the active chunk (as `state` now holds it) up to waypoint k + 1 with the
        wrench now."""
        t = context.get_time()
        t_active = state.get_vector(self._meta).GetAtIndex(_T_ACTIVE)
        k = max(math.floor((t - t_active) / self._action_period + _EPS), 0)
        target, done = min(k + 1, self._T - 1), int(state.get_vector(self._decoded).GetAtIndex(0))
        if done >= target:
            return
        obs = self._observation(context)
        T, A, H = self._T, self._A, self._H
        chunk = state.get_vector(self._active).value().copy()
        z = state.get_vector(self._z_active).value().copy()
        u = torch.tensor(state.get_vector(self._u["active"]).value().reshape(1, T, H)[:, done + 1:target + 1],
                         dtype=self._dtype)
        h = torch.tensor(z[None, done * H:(done + 1) * H], dtype=self._dtype)  # y_done: the GRU's state
        with torch.inference_mode():
            actions, y = self._backbone.decode(u, obs[:, None, -WRENCH:].expand(-1, u.shape[1], -1), h)
        actions = actions.to(torch.float64).numpy().reshape(-1, A)
        y = y.to(torch.float64).numpy().reshape(-1, H)
        if not (np.isfinite(actions).all() and np.isfinite(y).all()):
            raise RuntimeError(f"the fast decoder returned non-finite waypoints {done + 1}–{target} (t={t})")
        if self.interpolation == "linear":
            chunk_index = int(state.get_vector(self._meta).GetAtIndex(_CHUNK_COUNT)) - 1
            self._check_rotations(actions, chunk_index, t)
        chunk[(done + 1) * A:(target + 1) * A] = actions.reshape(-1)
        z[(done + 1) * H:(target + 1) * H] = y.reshape(-1)
        state.set_value(self._active, chunk)
        state.set_value(self._z_active, z)
        state.set_value(self._decoded, [float(target)])
