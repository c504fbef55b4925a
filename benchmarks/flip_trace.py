"""Flip Chip Box, one held-out seed, frozen policies side by side: the right arm's pose target and
TCP (x, z in the world), the right wrist's |f| and the box's tilt every 0.5 s from 3 s — the
trace behind the force-aware baselines' Flip result (docs/results/baselines_20).

    python benchmarks/flip_trace.py [--seed 2000] [--kinds flow forcevla]
"""

import argparse

import numpy as np


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=2000)
    parser.add_argument("--kinds", nargs="+", default=["flow", "forcevla"])
    args = parser.parse_args()

    import torch

    from unireflex_drake.checkpoints import checkpoint_path
    from unireflex_drake.evaluate.heldout import check_heldout
    from unireflex_drake.evaluation import episode_override, evaluate_episode_log
    from unireflex_drake.networks.checkpoint import load_checkpoint
    from unireflex_drake.scenario import load_scenario
    from unireflex_drake.tasks.flip_chip_box import box_tilt_deg

    torch.set_num_threads(1)
    check_heldout([("flip_chip_box", args.seed)], [checkpoint_path(k) for k in args.kinds])
    for kind in args.kinds:
        scenario = load_scenario("flip_chip_box_demo", override=episode_override(args.seed, 12.0, ""))
        log = evaluate_episode_log(scenario, load_checkpoint(checkpoint_path(kind)), None,
                                   ports=["right_vic/pose_target", "right.tcp_pose", "right.wrench"])
        a = log.arrays
        t = np.asarray(a["time"])
        target, tcp = np.asarray(a["right_vic/pose_target"]), np.asarray(a["right.tcp_pose"])
        force = np.linalg.norm(np.asarray(a["right.wrench"])[:, 3:], axis=1)
        tilt = box_tilt_deg(scenario.flip_chip_box, a["keypoints_true"])
        print(f"{kind}, Flip Chip Box seed {args.seed}")
        for ts in np.arange(3.0, t[-1] + 1e-9, 0.5):
            i = min(int(np.searchsorted(t, ts)), len(t) - 1)
            print(f"  t={t[i]:5.2f}  target x={target[i, 0]:.3f} z={target[i, 2]:.3f}  "
                  f"tcp x={tcp[i, 0]:.3f} z={tcp[i, 2]:.3f}  |f|={force[i]:5.1f} N  tilt={tilt[i]:5.1f}°")


if __name__ == "__main__":
    main()
