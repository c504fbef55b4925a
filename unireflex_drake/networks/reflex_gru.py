"""The fast reflex network of the paper, Eq. (4)-(7).

    z'_t = align(z, t)                                   temporal alignment to the fast step t
    u_t  = [f_slow(z'_t) ⊕ f_ext(e_t) ⊕ Emb(t)]           (4)
    h_0  = f_init(pool(z) ⊕ pose_0)                        at each new chunk
    h_t  = GRU(u_t, h_{t-1})                               (5)
    [Δx, F_ref, Φ_K] = G(h_t, u_t)                         (6)-(7)

per arm. Δx is where the Phase II target sits relative to the chunk's pose target: the VIC's
x_reflex = the chunk's target − [Δx; no rotation] (composed in the diagram). The labels are the
demonstrations' Δx = x_master − x_slave: the policy commands the master's pose, so the target
lands where the demonstrations' slave was, and F_ref = F_intent supplies the push — at the
contact K·x̃ + F_ref = F_intent, with no path from the measured pose or velocity into the
target (the spring stays a spring). Δx is bounded to ±``delta_x_max`` per axis (tanh).

The feedback e_t is ``FEEDBACK`` (``reflex_feedback.py``): both arms' TCP pose and both gates
g — the contact state, not the force magnitude (a reflex fed the wrench learns to echo it:
F_intent ≈ the measured force in every demonstration). It is normalised inside with buffers
(identity by default); Δx and F_ref are unnormalised with ``out_mean``/``out_std``; Φ_K is a
sigmoid in [0, 1].
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

# Output layout (B, 18): per arm [Δx (3), F_ref (3) force on the environment, Φ_K (3)], world frame.
ARM_OUTPUTS = (("delta_x", 3), ("F_ref", 3), ("Phi_K", 3))
REFLEX_SLICES = {}
_offset = 0
for _arm in ("left", "right"):
    REFLEX_SLICES[_arm] = {}
    for _name, _size in ARM_OUTPUTS:
        REFLEX_SLICES[_arm][_name] = slice(_offset, _offset + _size)
        _offset += _size
REFLEX_OUTPUT_DIM = _offset
LEFT_DELTA_X, LEFT_F_REF, LEFT_PHI_K = (REFLEX_SLICES["left"][n] for n, _ in ARM_OUTPUTS)
RIGHT_DELTA_X, RIGHT_F_REF, RIGHT_PHI_K = (REFLEX_SLICES["right"][n] for n, _ in ARM_OUTPUTS)


def _check_shape(name: str, x: Tensor, expected: tuple) -> None:
    """Raise if x's shape differs from expected (None entries match any size)."""
    ok = x.ndim == len(expected) and all(e is None or s == e for s, e in zip(x.shape, expected))
    if not ok:
        want = "(" + ", ".join("*" if e is None else str(e) for e in expected)
        want += ",)" if len(expected) == 1 else ")"
        raise ValueError(f"{name} has shape {tuple(x.shape)}, expected {want}")


def _mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.SiLU(), nn.Linear(d_hidden, d_out))


class ReflexGRU(nn.Module):
    """Intent-conditioned GRU reflex: (z, e_t, t) -> (B, 18) per fast step, hidden state carried.

    latent_dim H and horizon T_slow: the backbone's z (B, T, H); feedback_dim F: e_t (B, F);
    pose_dim P: both arms' TCP pose at chunk start (B, P), used only for h_0;
    fast_steps_per_action: fast steps per chunk action (10 = 100 Hz reflex / 10 Hz actions; a
    fraction such as 2.5 for a 25 Hz reflex is allowed: the alignment interpolates z);
    max_fast_steps: rows of the step embedding (indices beyond it use the last row);
    delta_x_max: the bound of each Δx component [m].

    ``contract`` (a dict, set by Stage II and saved with the weights): what a diagram must match
    to run it — rates, latency, chunk refresh, the feedback layout, the gate's parameters
    (``networks.reflex_checkpoint``, checked by ``MakeUniReflexDiagram``).
    """

    def __init__(self, latent_dim: int, horizon: int, feedback_dim: int, pose_dim: int = 18,
                 hidden_dim: int = 256, fast_steps_per_action: float = 10,
                 max_fast_steps: int | None = None, slow_embed_dim: int = 128,
                 ext_embed_dim: int = 64, step_embed_dim: int = 32, decoder_dim: int = 256,
                 delta_x_max: float = 0.02):
        super().__init__()
        if not (math.isfinite(fast_steps_per_action) and fast_steps_per_action >= 1):
            raise ValueError(f"fast_steps_per_action must be finite and >= 1, got {fast_steps_per_action}")
        if not (math.isfinite(delta_x_max) and delta_x_max > 0):
            raise ValueError(f"delta_x_max must be finite and > 0 m, got {delta_x_max}")
        if max_fast_steps is None:
            max_fast_steps = math.ceil(horizon * fast_steps_per_action)
        dims = dict(latent_dim=latent_dim, horizon=horizon, feedback_dim=feedback_dim,
                    pose_dim=pose_dim, hidden_dim=hidden_dim, max_fast_steps=max_fast_steps,
                    slow_embed_dim=slow_embed_dim, ext_embed_dim=ext_embed_dim,
                    step_embed_dim=step_embed_dim, decoder_dim=decoder_dim)
        for name, v in dims.items():
            if int(v) < 1:
                raise ValueError(f"{name} must be >= 1, got {v}")
        # the constructor's arguments (what a checkpoint stores)
        self.dims = {**{name: int(v) for name, v in dims.items()},
                     "fast_steps_per_action": float(fast_steps_per_action),
                     "delta_x_max": float(delta_x_max)}
        self.contract: dict = {}
        self.latent_dim, self.horizon, self.feedback_dim = int(latent_dim), int(horizon), int(feedback_dim)
        self.pose_dim, self.hidden_dim = int(pose_dim), int(hidden_dim)
        self.fast_steps_per_action, self.max_fast_steps = float(fast_steps_per_action), int(max_fast_steps)
        self.delta_x_max = float(delta_x_max)
        u_dim = slow_embed_dim + ext_embed_dim + step_embed_dim
        # One layer each: u only ever enters linear maps (GRU W_ih, decoder layer 1), so a second
        # linear layer here would be redundant, and each layer costs ~15 µs on the 100 Hz path.
        self.f_slow = nn.Sequential(nn.Linear(latent_dim, slow_embed_dim), nn.SiLU())
        self.f_ext = nn.Sequential(nn.Linear(feedback_dim, ext_embed_dim), nn.SiLU())
        self.emb = nn.Embedding(max_fast_steps, step_embed_dim)
        self.pool_score = nn.Linear(latent_dim, 1)  # learned attention pooling of z over T
        self.f_init = nn.Sequential(_mlp(latent_dim + pose_dim, hidden_dim, hidden_dim), nn.Tanh())
        self.cell = nn.GRUCell(u_dim, hidden_dim)
        self.decoder = nn.Sequential(nn.Linear(hidden_dim + u_dim, decoder_dim), nn.SiLU(),
                                     _mlp(decoder_dim, decoder_dim, REFLEX_OUTPUT_DIM))
        self.register_buffer("feedback_mean", torch.zeros(feedback_dim))
        self.register_buffer("feedback_std", torch.ones(feedback_dim))
        self.register_buffer("pose_mean", torch.zeros(pose_dim))
        self.register_buffer("pose_std", torch.ones(pose_dim))
        self.register_buffer("out_mean", torch.zeros(REFLEX_OUTPUT_DIM))
        self.register_buffer("out_std", torch.ones(REFLEX_OUTPUT_DIM))
        phi = torch.zeros(REFLEX_OUTPUT_DIM, dtype=torch.bool)
        bounded = torch.zeros(REFLEX_OUTPUT_DIM, dtype=torch.bool)
        for arm in REFLEX_SLICES.values():
            phi[arm["Phi_K"]] = True
            bounded[arm["delta_x"]] = True
        self.register_buffer("phi_mask", phi, persistent=False)
        self.register_buffer("bounded_mask", bounded, persistent=False)
        self.register_buffer("slow_positions", torch.arange(float(horizon)), persistent=False)

    def set_normalizer(self, feedback_mean, feedback_std, out_mean, out_std,
                       pose_mean=None, pose_std=None) -> None:
        """Set statistics: feedback (F,), outputs (18,), pose (P,) (pose optional). Std > 0.

        Φ_K entries of out_mean/out_std must stay 0/1: Φ_K is a sigmoid, not unnormalised."""
        stats = {"feedback_mean": (feedback_mean, self.feedback_dim, False),
                 "feedback_std": (feedback_std, self.feedback_dim, True),
                 "out_mean": (out_mean, REFLEX_OUTPUT_DIM, False),
                 "out_std": (out_std, REFLEX_OUTPUT_DIM, True)}
        if pose_mean is not None or pose_std is not None:
            stats["pose_mean"] = (pose_mean, self.pose_dim, False)
            stats["pose_std"] = (pose_std, self.pose_dim, True)
        checked = {}
        for name, (value, dim, positive) in stats.items():
            if value is None:
                raise ValueError(f"{name} is None; pass pose_mean and pose_std together")
            v = torch.as_tensor(value, dtype=torch.float32)
            _check_shape(name, v, (dim,))
            if not torch.isfinite(v).all() or (positive and not (v > 0).all()):
                raise ValueError(f"{name} must be finite{' and > 0' if positive else ''}, got {v.tolist()}")
            checked[name] = v
        phi = self.phi_mask.cpu()
        if (checked["out_mean"][phi] != 0).any() or (checked["out_std"][phi] != 1).any():
            raise ValueError("out_mean/out_std Φ_K entries must be 0/1: Φ_K is a sigmoid")
        for name, v in checked.items():
            getattr(self, name).copy_(v)

    # ---- pieces of Eq. (4)-(7) ----------------------------------------------------------------
    def _align(self, z: Tensor, steps: Tensor) -> Tensor:
        """z (B, T, H), steps (B, N) long -> z' (B, N, H), linear interpolation along the chunk.

        Interpolation weights are hat functions w_j = max(0, 1 - |s - j|) of the slow position s."""
        s = (steps.to(z.dtype) / self.fast_steps_per_action).clamp(0.0, self.horizon - 1)  # (B, N)
        w = torch.relu(1.0 - (s.unsqueeze(-1) - self.slow_positions).abs())  # (B, N, T)
        return torch.bmm(w, z)  # (B, N, H)

    def align(self, z: Tensor, step: Tensor) -> Tensor:
        """z (B, T, H), step (B,) long fast-step index -> z'_t (B, H) at slow position step/fast_steps."""
        _check_shape("z", z, (None, self.horizon, self.latent_dim))
        _check_shape("step", step, (z.shape[0],))
        return self._align(z, step.unsqueeze(1)).squeeze(1)

    def _inputs(self, z: Tensor, feedback: Tensor, steps: Tensor) -> Tensor:
        """z (B, T, H), feedback (B, N, F), steps (B, N) -> u (B, N, U) of Eq. (4)."""
        e = (feedback - self.feedback_mean) / self.feedback_std  # (B, N, F)
        emb = self.emb(steps.clamp(0, self.max_fast_steps - 1))  # (B, N, E)
        return torch.cat([self.f_slow(self._align(z, steps)), self.f_ext(e), emb], dim=-1)

    def _decode(self, h: Tensor, u: Tensor) -> Tensor:
        """h (..., hidden), u (..., U) -> (..., 18) in physical units: Φ_K in [0, 1], each Δx
        component in (−delta_x_max, delta_x_max)."""
        raw = self.decoder(torch.cat([h, u], dim=-1))
        value = raw * self.out_std + self.out_mean
        bounded = self.delta_x_max * torch.tanh(value / self.delta_x_max)
        return torch.where(self.phi_mask, torch.sigmoid(raw),
                           torch.where(self.bounded_mask, bounded, value))

    def initial_hidden(self, z: Tensor, pose0: Tensor) -> Tensor:
        """z (B, T, H), pose0 (B, P) (both arms' TCP pose at chunk start) -> h_0 (B, hidden)."""
        _check_shape("z", z, (None, self.horizon, self.latent_dim))
        _check_shape("pose0", pose0, (z.shape[0], self.pose_dim))
        a = torch.softmax(self.pool_score(z), dim=1)  # (B, T, 1)
        pooled = (a * z).sum(dim=1)  # (B, H)
        p = (pose0 - self.pose_mean) / self.pose_std  # (B, P)
        return self.f_init(torch.cat([pooled, p], dim=-1))

    # ---- public stepping ----------------------------------------------------------------------
    def step(self, z: Tensor, feedback: Tensor, step_index: Tensor, h_prev: Tensor) -> tuple[Tensor, Tensor]:
        """One fast step: z (B, T, H), feedback (B, F), step_index (B,) long, h_prev (B, hidden)
        -> (out (B, 18), h (B, hidden))."""
        _check_shape("z", z, (None, self.horizon, self.latent_dim))
        B = z.shape[0]
        _check_shape("feedback", feedback, (B, self.feedback_dim))
        _check_shape("step_index", step_index, (B,))
        _check_shape("h_prev", h_prev, (B, self.hidden_dim))
        u = self._inputs(z, feedback.unsqueeze(1), step_index.unsqueeze(1)).squeeze(1)  # (B, U)
        h = self.cell(u, h_prev)  # (B, hidden)
        return self._decode(h, u), h

    # ---- the compiled step (kernels/reflex_step.py) ------------------------------------------
    def step_weights(self) -> dict[str, "np.ndarray"]:
        """The per-step weights as float32 numpy arrays, matrices transposed (input-major):
        the fields of ``kernels.reflex_step.ReflexStepWeights``."""
        import numpy as np

        S, E = self.f_slow[0].out_features, self.f_ext[0].out_features
        H = self.hidden_dim
        d1, d2, d3 = self.decoder[0], self.decoder[2][0], self.decoder[2][2]
        f32 = lambda t: np.ascontiguousarray(t.detach().to(torch.float32).cpu().numpy())
        W_ih = self.cell.weight_ih  # (3H, U), U = [slow S | ext E | step embedding]
        return dict(feedback_mean=f32(self.feedback_mean), feedback_std=f32(self.feedback_std),
                    W_e=f32(self.f_ext[0].weight.T), b_e=f32(self.f_ext[0].bias),
                    W_ia=f32(W_ih[:, S:S + E].T), W_hh=f32(self.cell.weight_hh.T),
                    b_hh=f32(self.cell.bias_hh), W_dh=f32(d1.weight[:, :H].T),
                    W_da=f32(d1.weight[:, H + S:H + S + E].T), W_2=f32(d2.weight.T), b_2=f32(d2.bias),
                    W_3=f32(d3.weight.T), b_3=f32(d3.bias), out_mean=f32(self.out_mean),
                    out_std=f32(self.out_std), sigmoid=self.phi_mask.cpu().numpy().copy(),
                    bounded=self.bounded_mask.cpu().numpy().copy(),
                    bound=np.float32(self.delta_x_max))

    def chunk_tables(self, z: Tensor) -> tuple["np.ndarray", "np.ndarray"]:
        """z (1, T, H) -> (G (N, 3H), D (N, decoder_dim)) float32 numpy, N = max_fast_steps: for
        every fast step t of the chunk, what f_slow(z'_t) and Emb(t) (and the biases) add to the
        GRU's input map and to the decoder's first layer (``kernels.reflex_step``)."""
        _check_shape("z", z, (1, self.horizon, self.latent_dim))
        S, E = self.f_slow[0].out_features, self.f_ext[0].out_features
        H = self.hidden_dim
        steps = torch.arange(self.max_fast_steps, device=z.device)
        slow = self.f_slow(self._align(z, steps[None]))[0]  # (N, S)
        emb = self.emb(steps)  # (N, P)
        W_ih, d1 = self.cell.weight_ih, self.decoder[0]
        G = slow @ W_ih[:, :S].T + emb @ W_ih[:, S + E:].T + self.cell.bias_ih
        D = slow @ d1.weight[:, H:H + S].T + emb @ d1.weight[:, H + S + E:].T + d1.bias
        return (G.detach().to(torch.float32).contiguous().numpy(),
                D.detach().to(torch.float32).contiguous().numpy())

    def forward_sequence(self, z: Tensor, pose0: Tensor, feedback: Tensor) -> Tensor:
        """Teacher-forced roll-out over N fast steps from a fresh chunk (steps 0..N-1):
        z (B, T, H), pose0 (B, P), feedback (B, N, F) -> (B, N, 18). Equals repeated ``step``."""
        _check_shape("z", z, (None, self.horizon, self.latent_dim))
        B = z.shape[0]
        _check_shape("feedback", feedback, (B, None, self.feedback_dim))
        N = feedback.shape[1]
        steps = torch.arange(N, device=z.device).expand(B, N)  # (B, N)
        u = self._inputs(z, feedback, steps)  # (B, N, U), all steps at once
        h = self.initial_hidden(z, pose0)  # (B, hidden)
        hs = []
        for n in range(N):  # the hidden state is carried, never re-run over a window
            h = self.cell(u[:, n], h)
            hs.append(h)
        return self._decode(torch.stack(hs, dim=1), u)  # (B, N, 18)

    forward = forward_sequence
