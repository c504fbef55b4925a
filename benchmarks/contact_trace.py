"""One held-out episode of a task, frozen and (with --reflex) UniReflex on the same seed, printed
every --step seconds: the contact arm's force along the task's contact axis and the wrist's
|f|, the task's own progress (below), the chunk's pose target (world, m), and with the reflex
the gate g, F_ref, Δx and the translational stiffness — the trace behind a Phase II cell.

    python benchmarks/contact_trace.py --task flip_chip_box --seed 2011 --kinds flow --reflex
    python benchmarks/contact_trace.py --task plug_charger --seed 2000 --kinds dp --reflex --t0 5
    python benchmarks/contact_trace.py --task flip_chip_box --seed 2000 --kinds flow forcevla
    python benchmarks/contact_trace.py --task wipe_curve --seed 2023 --reflex --override "{tcp_bias: {enabled: true}}"

Progress per task: Flip Chip Box the box's tilt [deg] (0 flat, 90 upright; a box leaning past
upright on the wall reads below 90) and its centre (x, z) [m]; Plug Charger the plug tip in the
socket frame [mm] (x, y across the mouth: it enters at |x|, |y| ≤ the 1 mm clearance; z below
the mouth is negative); Peel Note the share of bonds broken; the wipes whether the force is
inside the Phase II band (half to twice the target force), and once per episode what became of
each strip bin (``tasks.wiping.strip_bins``: wiped, pressed outside the band, off the line, or
never reached — the last is where the chunk took the pad, which no force can change).
"""

import argparse

import numpy as np

from unireflex_drake.tasks import TASKS
from unireflex_drake.tasks.wiping import BIN_STATES, BIN_SYMBOLS

# The chunk's pose target of each arm's VIC (where the frozen policy sends the hand).
TARGET_PORTS = ("left_vic/pose_target", "right_vic/pose_target")


def progress(task: str, cfg, run: dict, i: np.ndarray) -> list[str]:
    """The task's progress column at the sample indices `i` of `run` (``showcase.run_one``)."""
    arrays = run["arrays"]
    kp = np.asarray(arrays["keypoints_true"], float)
    if task == "flip_chip_box":
        from unireflex_drake.tasks.flip_chip_box import box_tilt_deg

        tilt, centre = box_tilt_deg(cfg, kp[i]), kp[i, :3]
        return [f"tilt={a:5.1f}° box=({c[0]:.3f}, {c[2]:.3f})" for a, c in zip(tilt, centre)]
    if task == "plug_charger":
        from unireflex_drake.tasks.plug_charger import charger_in_socket_frame

        tip, _ = charger_in_socket_frame(kp[i])
        return [f"tip=({x:6.1f}, {y:6.1f}, {z:6.1f}) mm" for x, y, z in 1e3 * tip]
    if task == "peel_note":
        return [f"detached={d:4.2f}" for d in np.asarray(arrays["task_state"])[i, 0]]
    low, high = run["band"]
    return [f"in band [{low:.1f}, {high:.1f}] N: {int(low <= f <= high)}" for f in run["contact"][0][i]]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=sorted(TASKS), default="flip_chip_box")
    parser.add_argument("--seed", type=int, default=2000)
    parser.add_argument("--kinds", nargs="+", default=["dp"])
    parser.add_argument("--reflex", action="store_true", help="also run UniReflex + each kind")
    parser.add_argument("--duration", type=float, default=12.0)
    parser.add_argument("--t0", type=float, default=3.0, help="first printed time [s]")
    parser.add_argument("--step", type=float, default=0.5, help="print period [s]")
    parser.add_argument("--override", default="",
                        help="a scenario YAML override for the episode, e.g. a recovery "
                             "condition's '{tcp_bias: {enabled: true}}'")
    args = parser.parse_args()

    import torch

    from unireflex_drake.checkpoints import checkpoint_path, reflex_checkpoint_path
    from unireflex_drake.evaluate.heldout import check_heldout
    from unireflex_drake.evaluation import episode_override
    from unireflex_drake.networks.checkpoint import load_checkpoint
    from unireflex_drake.networks.reflex_checkpoint import load_reflex
    from unireflex_drake.scenario import load_scenario
    from unireflex_drake.showcase import run_one

    torch.set_num_threads(1)
    files = [checkpoint_path(k) for k in args.kinds]
    files += [reflex_checkpoint_path(k) for k in args.kinds] if args.reflex else []
    check_heldout([(args.task, args.seed)], files)
    scenario = load_scenario(f"{args.task}_demo",
                             override=episode_override(args.seed, args.duration, args.override))
    cfg = getattr(scenario, args.task)
    for kind in args.kinds:
        backbone = load_checkpoint(checkpoint_path(kind))
        reflexes = [None] + ([load_reflex(reflex_checkpoint_path(kind), backbone)] if args.reflex else [])
        for reflex in reflexes:
            run = run_one(scenario, backbone, reflex, ports=TARGET_PORTS)
            a, r = run["arrays"], run["result"]
            force, engaged, target = run["contact"]
            arm = run["contact_arm"]
            t = np.asarray(a["time"])
            i = np.unique(np.minimum(np.searchsorted(t, np.arange(args.t0, t[-1] + 1e-9, args.step)),
                                     len(t) - 1))
            wrist = np.linalg.norm(np.asarray(a[f"{arm}.wrench"])[:, 3:], axis=1)
            chunk = np.asarray(a[f"{arm}_vic/pose_target"])[:, :3]
            name = f"{kind} + UniReflex" if reflex is not None else f"{kind} frozen"
            print(f"{name}, {args.task} seed {args.seed}: Phase I {r['phase_I']:.0f}, Phase II "
                  f"{r['phase_II']:.0f}, safe stops {r.get('safety_stops', 0):.0f}; {arm} arm, "
                  f"target force {target} N")
            for trip_arm, trip in run["safety"].items():
                if trip is not None:
                    print(f"  safe stop: {trip_arm} arm, {trip}")
            if "strip_bins" in r:  # a wipe: what became of each strip bin, start to end
                legend = ", ".join(f"{c} {state}" for c, state in zip(BIN_SYMBOLS, BIN_STATES))
                print(f"  strip bins {r['strip_bins']} ({legend}): coverage "
                      f"{r['strip_coverage']:.2f}, reached {r['strip_reached']:.2f}")
            for j, p in zip(i, progress(args.task, cfg, run, i)):
                line = (f"  t={t[j]:5.2f}  engaged={int(engaged[j])}  F={force[j]:5.1f} N  "
                        f"|f|={wrist[j]:5.1f} N  {p}  chunk target={np.array2string(chunk[j], precision=3)} m")
                if reflex is not None:
                    g = np.asarray(a[f"{arm}_gate/gate"])[j, 0]
                    F_ref = np.asarray(a[f"gru_reflex/{arm}.F_ref"])[j]
                    dx = 1e3 * np.asarray(a[f"gru_reflex/{arm}.delta_x"])[j]
                    K = np.asarray(a[f"{arm}_vic/stiffness"])[j][-3:]
                    line += (f"  g={g:.2f}  F_ref={np.array2string(F_ref, precision=1)} N  "
                             f"Δx={np.array2string(dx, precision=1)} mm  K={np.array2string(K, precision=0)} N/m")
                print(line)


if __name__ == "__main__":
    main()
