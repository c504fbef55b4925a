"""Table 4, measured: the backward cost of Stage II (the reflex only) vs joint fine-tuning.

    python benchmarks/training_cost.py [--rows all] [--batch 8] [--fast-steps 100] [--repeats 3]
        [--device cpu|cuda] [--threads 2]

For each backbone size (the three shipped ones, a DP U-Net of the paper's ≈450 M parameters with
H = 256, and a π0-style action expert of H = 1024 with 18 blocks, π0's expert shape), side by side
on one batch of the same random data:

- (a) **Stage II**: the backbone frozen; z comes from its sampled chunk (in training: the latent
  cache); the loss is the reflex's teacher-forced sequence over `fast-steps` fast steps
  (pose MSE + force L1 + Φ_K BCE); only the reflex has gradients;
- (b) **joint fine-tuning**: the backbone's own training loss (one noised chunk) plus the reflex's
  loss on the z the backbone produces in that same forward pass (the final projection's input,
  with its graph), backpropagated through both.

Each (row, mode) runs in its own spawned process so that its peak memory is its own: on CPU the
peak resident-set growth over the step (forward + backward) above the built models; on CUDA
``torch.cuda.max_memory_allocated``. The backward time is the median of `repeats` after one warm-up.
Printed: slow/fast parameters, the trainable ratio of Stage II, backward ms of each, the speedup,
peak memory of each.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import statistics
import time

ROWS = {
    "dp": ("dp", {}),
    "flow": ("flow", {}),
    "wam": ("wam", {}),
    "dp-450M": ("dp", {"down_dims": [256, 1152, 2304]}),
    "flow-H1024": ("flow", {"width": 1024, "depth": 18, "heads": 8}),
}
DESCRIPTION = {"dp": "DP U-Net (shipped)", "flow": "π0-style expert (shipped)",
               "wam": "world-action model (shipped)", "dp-450M": "DP U-Net, paper scale",
               "flow-H1024": "π0-style expert, H = 1024"}


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2 ** 20


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux


def measure(row: str, mode: str, batch: int, fast_steps: int, repeats: int, device: str,
            threads: int) -> dict:
    """One (row, mode): {"backward_ms", "peak_mb", "slow_params", "fast_params", "trainable"}."""
    import torch

    from unireflex_drake.networks.conditioning import OBS_DIM
    from unireflex_drake.networks.reflex_feedback import FEEDBACK_DIM
    from unireflex_drake.networks.reflex_gru import REFLEX_OUTPUT_DIM, ReflexGRU
    from unireflex_drake.networks.registry import make_backbone
    from unireflex_drake.training.stage2 import freeze, reflex_loss

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    kind, overrides = ROWS[row]
    backbone = make_backbone(kind, overrides).to(device)
    reflex = ReflexGRU(latent_dim=backbone.latent_dim, horizon=backbone.horizon, feedback_dim=FEEDBACK_DIM,
                       max_fast_steps=max(fast_steps, backbone.horizon * 10)).to(device)
    g = torch.Generator().manual_seed(1)
    rand = lambda *shape: torch.randn(*shape, generator=g).to(device)
    data = {"obs": rand(batch, OBS_DIM), "action": rand(batch, backbone.horizon, backbone.action_dim),
            "task": torch.randint(0, backbone.num_tasks, (batch,), generator=g).to(device)}
    offsets = backbone.future_obs_offsets()
    if offsets:  # the world model also regresses future observations
        data["future_obs"] = rand(batch, len(offsets), OBS_DIM)
        data["future_obs_mask"] = torch.ones(batch, len(offsets), dtype=torch.bool, device=device)
    n = fast_steps
    target = torch.rand(batch, n, REFLEX_OUTPUT_DIM, generator=g).to(device)
    fast = {"pose0": rand(batch, 18), "feedback": rand(batch, n, FEEDBACK_DIM), "target": target,
            "mask": torch.ones(batch, n, dtype=torch.bool, device=device),
            "gate": torch.ones(batch, n, 2, device=device),
            "force_scale": torch.ones(batch, device=device)}
    weights = {"pose": 1.0, "force": 1.0, "stiffness": 0.5}

    if mode == "reflex":
        freeze(backbone)
        with torch.no_grad():
            _, z_cached = backbone.sample_chunk(data["obs"], task=data["task"])  # (B, T, H)
        trainable = list(reflex.parameters())

        def loss_fn():
            out = reflex.forward_sequence(z_cached, fast["pose0"], fast["feedback"])
            return reflex_loss(reflex, out, fast, weights)[0]
    else:
        backbone.train()
        trainable = list(backbone.parameters()) + list(reflex.parameters())
        captured = {}
        handle = backbone.final_projection.register_forward_pre_hook(
            lambda m, args: captured.__setitem__("x", args[0]))  # with its graph, unlike LatentHook

        def loss_fn():
            slow = backbone.loss(data, torch.Generator().manual_seed(2))
            x = captured["x"]
            z = x.transpose(1, 2) if backbone.latent_layout == "BHT" else x  # (B, T, H)
            out = reflex.forward_sequence(z, fast["pose0"], fast["feedback"])
            return slow + reflex_loss(reflex, out, fast, weights)[0]

    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated() / 2 ** 20
    else:
        base = _rss_mb()
    times = []
    for r in range(repeats + 1):
        for p in trainable:
            p.grad = None
        loss = loss_fn()
        sync()
        t0 = time.perf_counter()
        loss.backward()
        sync()
        if r:  # the first is a warm-up
            times.append(1e3 * (time.perf_counter() - t0))
    peak = (torch.cuda.max_memory_allocated() / 2 ** 20 - base if device.startswith("cuda")
            else _peak_rss_mb() - base)
    if mode == "joint":
        handle.remove()
    norm = lambda params: float(sum(p.grad.norm() ** 2 for p in params if p.grad is not None) ** 0.5)
    return {"backward_ms": statistics.median(times), "peak_mb": peak,
            "grad_norms": {"slow": norm(backbone.parameters()), "fast": norm(reflex.parameters())},
            "slow_params": sum(p.numel() for p in backbone.parameters()),
            "fast_params": sum(p.numel() for p in reflex.parameters()),
            "trainable": sum(p.numel() for p in trainable)}


def _run(args_tuple):
    return measure(*args_tuple)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", nargs="+", default=list(ROWS), choices=list(ROWS))
    parser.add_argument("--batch", type=int, default=8, help="windows per batch (default 8)")
    parser.add_argument("--fast-steps", type=int, default=100, help="reflex steps per window (default 100)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)

    ctx = mp.get_context("spawn")
    results = {}
    for row in args.rows:
        for mode in ("reflex", "joint"):
            with ctx.Pool(1) as pool:  # a fresh process per measurement: its own peak memory
                results[row, mode] = pool.apply(_run, ((row, mode, args.batch, args.fast_steps,
                                                        args.repeats, args.device, args.threads),))
            r = results[row, mode]
            print(f"  {row:11s} {mode:6s} backward {r['backward_ms']:9.1f} ms  peak {r['peak_mb']:8.1f} MB",
                  flush=True)

    print(f"\nTraining cost, batch {args.batch} × {args.fast_steps} fast steps, {args.device}, "
          f"{args.threads} threads (backward: median of {args.repeats})\n")
    print("| backbone | slow params | fast params | trainable ratio | backward Stage II [ms] | "
          "backward joint [ms] | speedup | peak Stage II [MB] | peak joint [MB] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for row in args.rows:
        a, b = results[row, "reflex"], results[row, "joint"]
        ratio = 100 * a["fast_params"] / (a["slow_params"] + a["fast_params"])
        print(f"| {DESCRIPTION[row]} | {a['slow_params'] / 1e6:.1f} M | {a['fast_params'] / 1e6:.2f} M | "
              f"{ratio:.2f} % | {a['backward_ms']:.1f} | {b['backward_ms']:.1f} | "
              f"{b['backward_ms'] / a['backward_ms']:.1f}× | {a['peak_mb']:.0f} | {b['peak_mb']:.0f} |")


if __name__ == "__main__":
    main()
