"""What Plug Charger's failures need: the hole's position. A diagnostic oracle, not a controller.

Table 2's ``manual`` row on Plug Charger holds the contact arm's target at the hand along the
push (``systems/axis_held_target.py``, the DAgger expert), so the press is the task's 5.1 N. This
script runs that row with one more term the diagram does not have: the target also moves across
the push by the simulator's *true* offset from the plug tip to the socket mouth (the keypoints
before their noise), and the hold along the push is released once the tip is within the hole's
clearance (held there too, DP opens the gripper while the plug is still entering). The VIC
blends it in by the gate, as it does x_reflex. If this inserts where the frozen policy and
UniReflex do not, those failures are the plug's lateral placement — which the reflex's inputs
(its poses, its gates, the backbone's action latent z) do not locate — not its press.

    python benchmarks/plug_alignment_oracle.py --seed0 2500 --trials 20 [--kinds dp] [--frozen]

The oracle is installed in each worker by replacing the diagram's ``AxisHeldTarget`` and
wrapping ``diagram._add_reflex`` to wire the station's ``keypoints_true`` into it: a probe of
the library's internals, kept here rather than in the package.
"""

import argparse
import multiprocessing as mp

import numpy as np

from unireflex_drake.systems.axis_held_target import AxisHeldTarget, _offset

TIP, MOUTH = 0, 2  # Plug Charger's keypoint rows (tasks/plug_charger.py): plug tip, socket mouth


class SocketAlignedTarget(AxisHeldTarget):
    """``AxisHeldTarget`` plus the true tip-to-mouth offset across the push (module docstring).
    Input ports: target, tcp_pose, keypoints_true (3K); output: target."""

    def __init__(self, push: np.ndarray, clearance: float = 0.001, num_keypoints: int = 5):
        super().__init__(push)
        self._clearance = clearance
        self._keypoints = self.DeclareVectorInputPort("keypoints_true", 3 * num_keypoints)

    def _calc(self, context, output) -> None:
        target = self._target.Eval(context).copy()
        kp = self._keypoints.Eval(context).reshape(-1, 3)
        across = kp[MOUTH] - kp[TIP]
        across -= across.dot(self._push) * self._push
        off_axis = np.clip((np.linalg.norm(across) - self._clearance / 2) / self._clearance, 0, 1)
        target[:3] -= off_axis * _offset(target, self._hand.Eval(context), self._push)
        target[:3] += across
        output.SetFromVector(target)


def install() -> None:
    """Puts the oracle in this process's diagram builder (idempotent; a pool initializer)."""
    from unireflex_drake import diagram

    if diagram.AxisHeldTarget is SocketAlignedTarget:
        return
    diagram.AxisHeldTarget = SocketAlignedTarget
    add_reflex = diagram._add_reflex

    def with_oracle(builder, scenario, station, *args, **kwargs):
        add_reflex(builder, scenario, station, *args, **kwargs)
        for arm in ("left", "right"):
            if builder.HasSubsystemNamed(f"{arm}_axis_held_target"):
                builder.Connect(station.GetOutputPort("keypoints_true"),
                                builder.GetSubsystemByName(f"{arm}_axis_held_target")
                                .GetInputPort("keypoints_true"))

    diagram._add_reflex = with_oracle


def run(spec: dict) -> dict:
    from unireflex_drake.evaluate.episode import run_spec

    return run_spec(spec)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kinds", nargs="+", default=["dp"])
    parser.add_argument("--seed0", type=int, default=2500)
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--frozen", action="store_true", help="also run the frozen policy")
    args = parser.parse_args()

    from tqdm import tqdm

    from unireflex_drake.evaluate import suites
    from unireflex_drake.evaluate.episode import ABLATION

    plan = suites.SuitePlan(trials=args.trials, seed0=args.seed0, kinds=tuple(args.kinds),
                            tasks=("plug_charger",))
    diagrams = (["frozen"] if args.frozen else []) + [f"{ABLATION}manual"]
    specs = [suites.episode_spec(plan, kind, "plug_charger", seed, d) for kind in args.kinds
             for seed in range(args.seed0, args.seed0 + args.trials) for d in diagrams]
    rows = {}
    with mp.get_context("spawn").Pool(args.workers, initializer=install) as pool:
        for rec in tqdm(pool.imap_unordered(run, specs), total=len(specs), desc="episodes"):
            r = rec["result"]
            rows.setdefault((rec["kind"], rec["diagram"]), []).append(r)
            tqdm.write(f"{rec['kind']} {rec['diagram']:>15} seed {rec['seed']}: Phase II "
                       f"{r.get('phase_II', 0):.0f}, depth {r.get('insertion_depth', 0):5.2f}, "
                       f"peak {r.get('max_contact_force_N', 0):5.1f} N {r.get('error', '')}")
    for (kind, diagram), results in sorted(rows.items()):
        name = "oracle" if diagram != "frozen" else "frozen"
        wins = sum(r.get("phase_II", 0) for r in results)
        print(f"{kind} {name}: Phase II {wins:.0f}/{len(results)} on seeds "
              f"{args.seed0}-{args.seed0 + args.trials - 1}")


if __name__ == "__main__":
    main()
