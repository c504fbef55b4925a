"""The fast reflex network of the paper, Eq. (4)-(7).

    z'_t = align(z, t)                                   temporal alignment to the fast step t
    u_t  = [f_slow(z'_t) ⊕ f_ext(e_t) ⊕ Emb(t)]           (4)
    h_0  = f_init(pool(z) ⊕ pose_0)                        at each new chunk
    h_t  = GRU(u_t, h_{t-1})                               (5)
    [x_reflex, F_ref, Φ_K] = G(h_t, u_t)                   (6)-(7)

Feedback e_t and pose_0 are normalised inside with buffers (identity by default); the regression
outputs (x_reflex, F_ref) are unnormalised with ``out_mean``/``out_std``; Φ_K is a sigmoid in [0, 1].
With ``pose_feedback_columns`` (the 18 feedback entries holding both arms' measured TCP pose),
x_reflex is a residual on the measured pose: x_reflex = pose(e_t) + Δ, the decoder giving Δ
(normalised by ``out_mean``/``out_std``, which then hold Δ's statistics): a pose correction near
where the arm is, as the paper's "single-step corrections", instead of an absolute pose the GRU
would have to reproduce from its inputs.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

# Output layout (B, 30): per arm [x_reflex(9) pose, F_ref(3) force in world frame, Φ_K(3)].
REFLEX_OUTPUT_DIM = 30
LEFT_X_REFLEX, LEFT_F_REF, LEFT_PHI_K = slice(0, 9), slice(9, 12), slice(12, 15)
RIGHT_X_REFLEX, RIGHT_F_REF, RIGHT_PHI_K = slice(15, 24), slice(24, 27), slice(27, 30)
REFLEX_SLICES = {
    "left": {"x_reflex": LEFT_X_REFLEX, "F_ref": LEFT_F_REF, "Phi_K": LEFT_PHI_K},
    "right": {"x_reflex": RIGHT_X_REFLEX, "F_ref": RIGHT_F_REF, "Phi_K": RIGHT_PHI_K},
}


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
    """Intent-conditioned GRU reflex: (z, e_t, t) -> (B, 30) per fast step, hidden state carried.

    latent_dim H and horizon T_slow: the backbone's z (B, T, H); feedback_dim F: e_t (B, F);
    pose_dim P: both arms' TCP pose at chunk start (B, P), used only for h_0;
    fast_steps_per_action: fast steps per chunk action (10 = 100 Hz reflex / 10 Hz actions; a
    fraction such as 2.5 for a 25 Hz reflex is allowed: the alignment interpolates z);
    max_fast_steps: rows of the step embedding (indices beyond it use the last row);
    pose_feedback_columns: None, or 18 feedback indices (left pose 9, right pose 9) that make
    x_reflex a residual on the measured pose (module docstring).
    """

    def __init__(self, latent_dim: int, horizon: int, feedback_dim: int, pose_dim: int = 18,
                 hidden_dim: int = 256, fast_steps_per_action: float = 10,
                 max_fast_steps: int | None = None, slow_embed_dim: int = 128,
                 ext_embed_dim: int = 64, step_embed_dim: int = 32, decoder_dim: int = 256,
                 pose_feedback_columns: list[int] | None = None):
        super().__init__()
        if not (math.isfinite(fast_steps_per_action) and fast_steps_per_action >= 1):
            raise ValueError(f"fast_steps_per_action must be finite and >= 1, got {fast_steps_per_action}")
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
                     "fast_steps_per_action": float(fast_steps_per_action)}
        pose_map = torch.zeros(feedback_dim, REFLEX_OUTPUT_DIM)  # feedback -> x_reflex's base
        if pose_feedback_columns is not None:
            cols = [int(c) for c in pose_feedback_columns]
            if len(cols) != 18 or not all(0 <= c < feedback_dim for c in cols):
                raise ValueError(f"pose_feedback_columns must be 18 indices in [0, {feedback_dim}), "
                                 f"got {pose_feedback_columns}")
            out_cols = [*range(LEFT_X_REFLEX.start, LEFT_X_REFLEX.stop),
                        *range(RIGHT_X_REFLEX.start, RIGHT_X_REFLEX.stop)]
            pose_map[cols, out_cols] = 1.0
            self.dims["pose_feedback_columns"] = cols
        self.residual_pose = pose_feedback_columns is not None
        self.latent_dim, self.horizon, self.feedback_dim = int(latent_dim), int(horizon), int(feedback_dim)
        self.pose_dim, self.hidden_dim = int(pose_dim), int(hidden_dim)
        self.fast_steps_per_action, self.max_fast_steps = float(fast_steps_per_action), int(max_fast_steps)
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
        phi[LEFT_PHI_K] = phi[RIGHT_PHI_K] = True
        self.register_buffer("phi_mask", phi, persistent=False)
        self.register_buffer("slow_positions", torch.arange(float(horizon)), persistent=False)
        self.register_buffer("pose_map", pose_map, persistent=False)

    def set_normalizer(self, feedback_mean, feedback_std, out_mean, out_std,
                       pose_mean=None, pose_std=None) -> None:
        """Set statistics: feedback (F,), outputs (30,), pose (P,) (pose optional). Std > 0.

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
            raise ValueError("out_mean/out_std Φ_K entries (12:15, 27:30) must be 0/1: Φ_K is a sigmoid")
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

    def _decode(self, h: Tensor, u: Tensor, feedback: Tensor) -> Tensor:
        """h (..., hidden), u (..., U), raw feedback (..., F) -> (..., 30) in physical units,
        Φ_K in [0, 1] (x_reflex on top of the measured pose when residual)."""
        raw = self.decoder(torch.cat([h, u], dim=-1))
        out = torch.where(self.phi_mask, torch.sigmoid(raw), raw * self.out_std + self.out_mean)
        return out + feedback @ self.pose_map if self.residual_pose else out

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
        -> (out (B, 30), h (B, hidden))."""
        _check_shape("z", z, (None, self.horizon, self.latent_dim))
        B = z.shape[0]
        _check_shape("feedback", feedback, (B, self.feedback_dim))
        _check_shape("step_index", step_index, (B,))
        _check_shape("h_prev", h_prev, (B, self.hidden_dim))
        u = self._inputs(z, feedback.unsqueeze(1), step_index.unsqueeze(1)).squeeze(1)  # (B, U)
        h = self.cell(u, h_prev)  # (B, hidden)
        return self._decode(h, u, feedback), h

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
                    residual=f32(self.pose_map))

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
        z (B, T, H), pose0 (B, P), feedback (B, N, F) -> (B, N, 30). Equals repeated ``step``."""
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
        return self._decode(torch.stack(hs, dim=1), u, feedback)  # (B, N, 30)

    forward = forward_sequence
