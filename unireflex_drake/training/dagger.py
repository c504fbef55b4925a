"""DAgger for Stage II: the loop's own states, labelled by a privileged expert.

    python -m unireflex_drake.training.dagger --kind dp [--tasks flip_chip_box]
        [--episodes 20] [--out data/dagger_dp.zarr] [--workers 2]

Why (issue 15): the demonstrations show only the states the scripted demonstrator visits. In the
loop the frozen backbone's chunk sends the hand where no demonstration went, and the reflex,
trained only on demonstration states, extrapolates there: on Flip it presses 40–68 N (peak;
frozen 12–29 N) down the tilting box's face, the demonstrations' own lead into it. DAgger
(Ross, Gordon & Bagnell, AISTATS 2011) aggregates the states the learner visits, labelled by
an expert:

1. roll out UniReflex + the frozen backbone (the shipped reflex: the learner) on the
   demonstrations' own layouts — the training seeds 0…episodes−1 of each task, under the
   evaluation's chunk executor (``evaluate.suites.EXECUTOR``), sampled every 10 ms like a
   demonstration;
2. label every sample with the expert, Table 2's ``manual`` schedule (95 % Phase II on Flip with
   DP where the learned reflex has 75 %): on the task's contact arm the task's target force
   along its contact axis (F_intent = −f·axis, the force on the environment; ReflexWindows then
   multiplies it by the gate, as for demonstrations), the chunk's own target (Δx = 0) and the
   base stiffness (K_label = diag(Φ_base)); nothing and the base stiffness for the other arm;
   x_master := the chunk's pose target (what the policy commanded). On an insertion (Plug
   Charger, ``TeleopScript.hold_axis_at_hand``) the expert holds the target at the hand along
   the push where the chunk's is deeper (Δx = that depth along the push,
   ``systems/axis_held_target.py``), so the press is f alone: the chunk's target sits
   ~12 mm past the socket's face, and the spring on it pressed 17–21 N, whose friction pins
   the plug beside the hole. In the loop (DP, validation seeds 2500–2519) that rule has frozen
   DP's Phase II on every seed (70 %) at F-err 0.24 (frozen 0.55, the learned reflex 0.94);
   holding the target on the socket's axis as well (from the layout's socket pose and the
   nominal grasp) inserted 1 of the first 7 seeds against 4: the policy's grasp is not the
   nominal one. With the simulator's true tip-to-mouth offset instead (an oracle,
   ``benchmarks/plug_alignment_oracle.py``) it inserts 18 of 20: Plug's failures are where the
   plug lands, 5–10 mm off a hole of 1 mm clearance, which the reflex's inputs do not locate,
   so an expert with that offset would label what no learner here could copy;
3. store each as a Stage II episode (``DAGGER_FIELDS``); ``Stage2Config.dagger`` trains on them
   beside the demonstrations.

(Releasing the expert's press where the chunk pulls the hand out — a 2 mm ramp on the chunk's
depth past the hand — was tried: DP's Flip fell from 68 to 62 % over seeds 2000–2049, because
frozen DP's chunk lifts off the box before it is upright and only a press that goes on
pushes it over. Holding the target at the hand along the axis instead, hybrid force/position
control, left only f to pivot the box: 0 of 2 flipped.)

A second round (DP: 40 Flip and 20 Plug rollouts of the shipped reflex, the insertion rule above,
``--dagger-repeat 4`` beside the first round's store) fitted the expert: teacher-forced on its
rollouts, F_ref's relative L1 to the labels fell from 0.75 to 0.14 on Flip and from 0.78 to 0.14
on Plug. The loop did not move: on validation seeds 2500–2539, Phase II 31/40 on Flip and 27/40
on Plug against the shipped reflex's 32/40 and 29/40, with lower peak forces. The expert is the
ceiling: the ``manual`` row itself has 16/20 on Flip (2500–2519), the reflex's own 16/20. The
round is not shipped.

A rerun completes what is missing; an episode already there from another backbone or reflex is
an error (the labels would mix learners).
"""

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from unireflex_drake.io import file_sha256
from unireflex_drake.jobs import consume, run_jobs, worker_init

DAGGER_FIELDS = {"time": (), "phase": (), "keypoints": None, "x_slave": (2, 9), "x_master": (2, 9),
                 "gripper": (2,), "wrench": (2, 6), "delta_x": (2, 3), "F_intent": (2, 3),
                 "K_label": (2, 3, 3)}
DEFAULT_TASKS = ("flip_chip_box",)  # where the learned press lost to the frozen policy
ARM_PORTS = ("tcp_pose", "wrench")
PHASE_I, PHASE_II = 1, 2


def label_rollout(arrays: dict, schedule: dict, phi_base, engaged: np.ndarray) -> dict[str, np.ndarray]:
    """The DAGGER_FIELDS of one rollout's sampled `arrays` (``rollout.run_episode``: time,
    observation, gripper, {arm}.tcp_pose, {arm}.wrench, {arm}_vic/pose_target), labelled by the
    expert (module docstring): `schedule` {arm: (F (3,), push (3,) or None)} its F_intent and
    the direction it holds the target at the hand along (``diagram.manual_schedule``), `phi_base` (3,) its Φ_K;
    `engaged` (N,) bool: where the task's contact is (the phase label)."""
    from unireflex_drake.station.bimanual_station import ARMS
    from unireflex_drake.systems.axis_held_target import axis_held_offset

    t = np.asarray(arrays["time"], float)
    n = len(t)
    F = np.stack([np.asarray(schedule[arm][0], float) for arm in ARMS])
    if F.shape != (2, 3) or not np.isfinite(F).all():
        raise ValueError(f"need a finite (3,) force per arm {ARMS}, got {schedule!r}")
    poses = [np.asarray(arrays[f"{arm}.tcp_pose"], float) for arm in ARMS]
    targets = [np.asarray(arrays[f"{arm}_vic/pose_target"], float) for arm in ARMS]
    delta = np.stack([np.zeros((n, 3)) if schedule[arm][1] is None else
                      axis_held_offset(target, pose, schedule[arm][1])
                      for arm, target, pose in zip(ARMS, targets, poses)], axis=1)
    obs = np.asarray(arrays["observation"], float)
    n_kp = obs.shape[1] - 2 * 9 - len(ARMS)  # observation = [keypoints, both poses, both grippers]
    if n_kp < 0 or not np.allclose(obs[:, n_kp:n_kp + 18], np.concatenate(poses, axis=1)):
        raise ValueError("the observation is not [keypoints, left pose, right pose, grippers] "
                         "(dataset.loader.observation's layout)")
    return {"time": t, "phase": np.where(np.asarray(engaged, bool), PHASE_II, PHASE_I).astype(np.int64),
            "keypoints": obs[:, :n_kp], "x_slave": np.stack(poses, axis=1),
            "x_master": np.stack(targets, axis=1),
            "gripper": np.asarray(arrays["gripper"], float),
            "wrench": np.stack([np.asarray(arrays[f"{arm}.wrench"], float) for arm in ARMS], axis=1),
            "delta_x": delta, "F_intent": np.broadcast_to(F, (n, 2, 3)).copy(),
            "K_label": np.broadcast_to(np.diag(np.asarray(phi_base, float)), (n, 2, 3, 3)).copy()}


def rollout_job(task: str, seed: int, backbone_path: str, reflex_path: str, duration: float) -> dict:
    """One labelled rollout (a pool job: names in, arrays out): ``{"arrays", "attrs"}``."""
    from pydrake.common.yaml import yaml_dump_typed

    from unireflex_drake.diagram import manual_schedule
    from unireflex_drake.evaluate.episode import _backbone, _reflex
    from unireflex_drake.evaluate.suites import EXECUTOR
    from unireflex_drake.evaluation import contact_force, episode_override, evaluate_episode_log
    from unireflex_drake.scenario import load_scenario
    from unireflex_drake.station.bimanual_station import ARMS

    start = time.perf_counter()
    override = episode_override(seed, duration, "", "none", EXECUTOR)
    scenario = load_scenario(f"{task}_demo", override=override)
    c = scenario.controllers
    reflex = _reflex(reflex_path, backbone_path, c.policy.action_period / c.reflex.period)
    ports = ("observation",) + tuple(f"{arm}.{p}" for arm in ARMS for p in ARM_PORTS) + tuple(
        f"{arm}_vic/pose_target" for arm in ARMS)
    log = evaluate_episode_log(scenario, _backbone(backbone_path), reflex, ports=ports)
    _, engaged, _ = contact_force(scenario, log.arrays, log.layout, log.held_masses)
    arrays = label_rollout(log.arrays, manual_schedule(scenario, log.layout), c.vic.base_phi(), engaged)
    attrs = {"seed": int(seed), "scenario_yaml": yaml_dump_typed(scenario), "dagger": True,
             "rollout_status": log.status, "safety_stops": sum(v is not None for v in log.safety.values()),
             "backbone_sha256": file_sha256(backbone_path), "reflex_sha256": file_sha256(reflex_path),
             "wall_s": time.perf_counter() - start}
    return {"arrays": arrays, "attrs": attrs}


def collect_dagger(out: str | Path, backbone: str, reflex: str, tasks=DEFAULT_TASKS,
                   episodes: int = 20, duration: float = 12.0, workers: int = 2,
                   progress: bool = True) -> dict[str, list[str]]:
    """Makes sure rollouts 0…episodes−1 (seeds 0…episodes−1) of each task are in the store at
    `out` (module docstring); returns {task: ids written}."""
    from tqdm import tqdm

    from unireflex_drake.dataset.store import EpisodeStore, episode_id

    if episodes < 1 or workers < 1 or not duration > 0:
        raise ValueError(f"need episodes >= 1, workers >= 1, duration > 0; got {episodes}, "
                         f"{workers}, {duration}")
    store = EpisodeStore(out, fields=DAGGER_FIELDS)
    digests = {"backbone_sha256": file_sha256(backbone), "reflex_sha256": file_sha256(reflex)}
    jobs = []
    for task in tasks:
        for i in range(episodes):
            eid = episode_id(i)
            if store.is_complete(task, eid):
                attrs = store.episode_group(task, eid).attrs
                for key, value in digests.items():
                    if attrs.get(key) != value:
                        raise ValueError(f"{out} [{task}/{eid}] was rolled out with {key} "
                                         f"{attrs.get(key)}, not {value}: a DAgger store holds "
                                         f"one learner's states (choose another --out)")
                continue
            jobs.append(((task, i), (task, i, str(backbone), str(reflex), float(duration))))
    written: dict[str, list[str]] = {task: [] for task in tasks}
    bar = tqdm(total=len(jobs), unit="rollout", disable=not progress, desc="dagger", file=sys.stderr)

    def write(outcome):
        task, i = outcome.key
        store.write_episode(task, episode_id(i), outcome.value["arrays"], outcome.value["attrs"])
        written[task].append(episode_id(i))

    outcomes = run_jobs(rollout_job, jobs, min(workers, max(1, len(jobs))), initializer=worker_init)
    failed = consume(outcomes, write, bar, lambda key: f"{key[0]}/{episode_id(key[1])}")
    if failed:
        raise RuntimeError(f"{len(failed)} rollout(s) failed (the others are kept; a rerun makes "
                           f"only the missing ones): " + "; ".join(failed[:5]))
    return written


def main(argv=None):
    from unireflex_drake.checkpoints import checkpoint_path, reflex_checkpoint_path
    from unireflex_drake.tasks import TASKS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", default="dp", help="the shipped backbone and its reflex")
    parser.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS), choices=sorted(TASKS))
    parser.add_argument("--episodes", type=int, default=20, help="rollouts per task (seeds 0…N−1)")
    parser.add_argument("--duration", type=float, default=12.0, help="[s] per rollout")
    parser.add_argument("--out", default=None, help="the store (default: data/dagger_{kind}.zarr)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    args = parser.parse_args(argv)
    out = args.out or f"data/dagger_{args.kind}.zarr"
    t0 = time.perf_counter()
    written = collect_dagger(out, str(checkpoint_path(args.kind)), str(reflex_checkpoint_path(args.kind)),
                             args.tasks, args.episodes, args.duration, args.workers)
    print(f"{out}: wrote {sum(map(len, written.values()))} rollouts in "
          f"{time.perf_counter() - t0:.0f} s ({ {t: len(v) for t, v in written.items()} })")


if __name__ == "__main__":
    main()
