"""One fast step of the trained reflex (``networks.ReflexGRU.step``), compiled, in float32.

The torch step costs ~1.3 ms right after a plant step (two dozen small ops, each paying the
dispatcher out of cache); this one ~40 µs. Per chunk, what depends only on z and the step index
— the aligned slow intent f_slow(z'_t) and the step embedding Emb(t) — enters the GRU's input
map and the decoder's first layer linearly, so ``ReflexGRU.chunk_tables`` computes those two
products for every step of the chunk at once (one torch call per chunk); each fast step then
runs, with e the raw feedback and t the step (clamped to the tables' last row):

    a  = SiLU(W_e (e − μ_e)/σ_e + b_e)                       f_ext(e_t)
    gᵢ = G[t] + W_ia a,   gₕ = W_hh h + b_hh                 GRU input and hidden maps
    r, z = σ(gᵢ,r + gₕ,r), σ(gᵢ,z + gₕ,z);  n = tanh(gᵢ,n + r ⊙ gₕ,n);  h' = (1 − z) ⊙ n + z ⊙ h
    d  = SiLU(D[t] + W_dh h' + W_da a);  d = SiLU(W_2 d + b_2);  y = W_3 d + b_3
    v  = y ⊙ σ_out + μ_out;  out = σ(y) where ``sigmoid``, b·tanh(v/b) where ``bounded``, else v

Weights are stored transposed (input-major), so each product is a run of contiguous axpy
loops that LLVM vectorises without reassociating sums. ``tests/test_reflex_network.py`` checks
the step against torch's to 1e-5.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit


class ReflexStepWeights(NamedTuple):
    """The per-step weights of a ReflexGRU, float32, matrices transposed (input-major)."""

    feedback_mean: np.ndarray  # (F,)
    feedback_std: np.ndarray  # (F,)
    W_e: np.ndarray  # (F, E) f_ext's linear layer
    b_e: np.ndarray  # (E,)
    W_ia: np.ndarray  # (E, 3H) the GRU input map's columns on f_ext's output
    W_hh: np.ndarray  # (H, 3H)
    b_hh: np.ndarray  # (3H,)
    W_dh: np.ndarray  # (H, D) the decoder's first layer on h
    W_da: np.ndarray  # (E, D) … on f_ext's output
    W_2: np.ndarray  # (D, D)
    b_2: np.ndarray  # (D,)
    W_3: np.ndarray  # (D, O)
    b_3: np.ndarray  # (O,)
    out_mean: np.ndarray  # (O,)
    out_std: np.ndarray  # (O,)
    sigmoid: np.ndarray  # (O,) bool: outputs squashed to [0, 1]
    bounded: np.ndarray  # (O,) bool: outputs bounded to (−bound, bound)
    bound: np.float32  # [m] (Δx)


@njit(cache=True)
def _axpy_rows(W, x, y):
    """y += Wᵀ x for W (len(x), len(y)), row by row (contiguous, vectorisable)."""
    for i in range(W.shape[0]):
        xi = x[i]
        if xi != 0.0:
            for j in range(W.shape[1]):
                y[j] += W[i, j] * xi


@njit(cache=True)
def _silu(x):
    for i in range(x.shape[0]):
        x[i] = x[i] / (np.float32(1.0) + math.exp(-x[i]))


@njit(cache=True)
def _sigmoid(x):
    return np.float32(1.0) / (np.float32(1.0) + math.exp(-x))


@njit(cache=True)
def reflex_step(w, G, Dt, feedback, step, h, out, h_out):
    """Writes one fast step's outputs (O,) into `out` and the next hidden state (H,) into
    `h_out` (module docstring): `G` (N, 3H) and `Dt` (N, D) are the chunk's tables, `feedback`
    (F,) the raw e_t, `step` the fast step index, `h` (H,) the hidden state."""
    f32 = np.float32
    row = min(step, G.shape[0] - 1)
    F_dim = feedback.shape[0]
    e = np.empty(F_dim, dtype=np.float32)
    for i in range(F_dim):
        e[i] = (f32(feedback[i]) - w.feedback_mean[i]) / w.feedback_std[i]
    a = w.b_e.copy()
    _axpy_rows(w.W_e, e, a)
    _silu(a)
    gi = G[row].copy()
    _axpy_rows(w.W_ia, a, gi)
    H = h.shape[0]
    h32 = np.empty(H, dtype=np.float32)  # the state as float32, whatever the caller's dtype
    for k in range(H):
        h32[k] = h[k]
    gh = w.b_hh.copy()
    _axpy_rows(w.W_hh, h32, gh)
    h_next = np.empty(H, dtype=np.float32)
    for k in range(H):
        r = _sigmoid(gi[k] + gh[k])
        z = _sigmoid(gi[H + k] + gh[H + k])
        n = math.tanh(gi[2 * H + k] + r * gh[2 * H + k])
        h_next[k] = (f32(1.0) - z) * n + z * h32[k]
    d = Dt[row].copy()
    _axpy_rows(w.W_dh, h_next, d)
    _axpy_rows(w.W_da, a, d)
    _silu(d)
    d2 = w.b_2.copy()
    _axpy_rows(w.W_2, d, d2)
    _silu(d2)
    y = w.b_3.copy()
    _axpy_rows(w.W_3, d2, y)
    for j in range(y.shape[0]):
        value = y[j] * w.out_std[j] + w.out_mean[j]
        if w.sigmoid[j]:
            out[j] = _sigmoid(y[j])
        elif w.bounded[j]:
            out[j] = w.bound * math.tanh(value / w.bound)
        else:
            out[j] = value
    for k in range(H):
        h_out[k] = h_next[k]
