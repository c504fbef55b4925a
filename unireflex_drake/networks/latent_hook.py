"""The read-only latent hook of paper Eq. (2)-(3): z = Hook(π_gen, o_t) ∈ R^{B × T_slow × H}.

A ``LatentHook`` is registered on one module of a (frozen) generative head, either

- ``on="input"``: a forward *pre*-hook on the final projection W_out (its input is Φ_dec's output), or
- ``on="output"``: a forward hook on Φ_dec itself,

and records what passes, without changing it (the hook functions return None, so the module's
input and output are untouched, and the tensor is stored as a detached copy). Every call
overwrites the one tensor kept, so after a denoising / integration loop it holds the last step
(k → 0); ``calls`` counts the calls since the last ``reset``. The layout of the hooked tensor is
declared, never guessed: ``"BTH"`` (a Linear head on (B, T, H) tokens, e.g. LeRobot π0's
``action_out_proj``) or ``"BHT"`` (a channel-first 1-D conv head, e.g. diffusion_policy's
``final_conv``); ``latent()`` returns (B, T, H) in both cases.

    with LatentHook(model.final_conv[1], layout="BHT") as hook:
        actions = sample(model, obs)  # any loop calling the module K times
    z = hook.latent()  # (B, T, H), from the last call; hook.calls == K

A hook never raises inside the policy's forward: a module whose hooked value is not a tensor
(a norm that returns ``(x, gate)``, as openpi's Gemma RMSNorm does) records what it got, and
``latent()`` then raises naming the module and the type; ``output_index=i`` takes element i of
a tuple output instead. Where to hook three codebases (found on their real classes at random
init, actions and weights bit-identical with the hook; the tests use same-shaped heads):
LeRobot diffusion ``diffusion.unet.final_conv[1]`` (input, ``"BHT"``), diffusion_policy
``model.final_conv[1]`` (input, ``"BHT"``), LeRobot π0 ``model.action_out_proj`` (input,
``"BTH"``). A policy serving
actions from a queue runs W_out only every ``n_action_steps`` calls, so its z belongs to the
chunk being executed.
"""

from __future__ import annotations

from torch import Tensor, nn

LAYOUTS = ("BTH", "BHT")


class LatentHook:
    """Records the last input (or output) of `module` as z (B, T, H); see the module docstring.

    `horizon` and `latent_dim`, when given, are checked against the recorded tensor."""

    def __init__(self, module: nn.Module, layout: str = "BTH", on: str = "input",
                 horizon: int | None = None, latent_dim: int | None = None,
                 output_index: int | None = None):
        if output_index is not None and on != "output":
            raise ValueError("output_index picks an element of a module's tuple output: it needs "
                             "on='output'")
        if layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
        if on not in ("input", "output"):
            raise ValueError(f"on must be 'input' (pre-hook on W_out) or 'output' (hook on Φ_dec), got {on!r}")
        if not isinstance(module, nn.Module):
            raise TypeError(f"LatentHook needs an nn.Module, got {type(module).__name__}")
        self.module, self.layout, self.on = module, layout, on
        self.horizon, self.latent_dim, self.output_index = horizon, latent_dim, output_index
        self.calls = 0
        self._last: Tensor | None = None
        self._problem: str | None = None  # what the last call gave instead of a tensor
        if on == "input":
            self._handle = module.register_forward_pre_hook(self._pre_hook)
        else:
            self._handle = module.register_forward_hook(self._post_hook)

    # ---- hook functions: record, return None (nothing is replaced) ----------------------------
    def _record(self, x, what: str) -> None:
        self.calls += 1
        if isinstance(x, Tensor):
            self._last, self._problem = x.detach().clone(), None  # only the last step is kept
        else:  # never raise inside the policy's forward: latent() reports it
            self._last = None
            self._problem = (f"LatentHook on {type(self.module).__name__} ({self.on}): its {what} "
                             f"is a {type(x).__name__}, not a tensor")

    def _pre_hook(self, module: nn.Module, args: tuple) -> None:
        self._record(args[0] if args else None, "first positional input" if args else
                     "call has no positional input (keyword arguments only)")

    def _post_hook(self, module: nn.Module, args: tuple, output) -> None:
        if self.output_index is None:
            self._record(output, "output")
        elif isinstance(output, (tuple, list)) and -len(output) <= self.output_index < len(output):
            self._record(output[self.output_index], f"output[{self.output_index}]")
        else:
            self._record(output, f"output (asked for element {self.output_index})")

    # ---- reading ------------------------------------------------------------------------------
    @property
    def kept(self) -> int:
        """How many tensors the hook holds (0 or 1)."""
        return 0 if self._last is None else 1

    def reset(self) -> None:
        """Forget the recorded tensor and the call count (e.g. before a new chunk)."""
        self.calls, self._last, self._problem = 0, None, None

    def latent(self) -> Tensor:
        """z (B, T, H) from the last call (a channel-first (B, H, T) tensor is transposed)."""
        if self._problem is not None:
            raise TypeError(self._problem + (": pass output_index=i to take element i of a tuple"
                                             if self.on == "output" else ""))
        if self._last is None:
            raise RuntimeError(f"LatentHook on {type(self.module).__name__} has not fired since "
                               f"its last reset")
        x = self._last
        if x.ndim != 3:
            raise RuntimeError(f"hooked tensor has shape {tuple(x.shape)}; layout {self.layout} needs 3 dims")
        z = x.transpose(1, 2).contiguous() if self.layout == "BHT" else x  # (B, T, H)
        for name, axis, want in [("horizon", 1, self.horizon), ("latent_dim", 2, self.latent_dim)]:
            if want is not None and z.shape[axis] != want:
                raise RuntimeError(f"z has shape {tuple(z.shape)} (from layout {self.layout}), "
                                   f"expected {name} {want} on axis {axis}")
        return z

    # ---- lifetime -----------------------------------------------------------------------------
    def remove(self) -> None:
        """Unregister the hook (the recorded tensor stays readable)."""
        self._handle.remove()

    def __enter__(self) -> "LatentHook":
        return self

    def __exit__(self, *exc) -> None:
        self.remove()
