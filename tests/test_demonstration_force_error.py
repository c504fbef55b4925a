"""benchmarks/demonstration_force_error.py scores a stored demonstration as an evaluated episode:
a press alternating ±20 % about the task's target force while the contact is engaged has F-err 0.2."""

import numpy as np
from benchmark_scripts import load_benchmark
from pydrake.common.yaml import yaml_dump_typed
from unireflex_drake.dataset.store import EpisodeStore, episode_id
from unireflex_drake.scenario import load_scenario
from unireflex_drake.tasks import TASKS, make_task_layout

FIELDS = {"time": (), "wrench": (2, 6), "gripper": (2,), "object_contact_forces": None,
          "keypoints_true": None, "task_state": None}


def test_a_press_alternating_about_the_target_has_the_f_err_of_its_spread(tmp_path):
    task, seed, n = "wipe_incline", 4, 200
    scenario = load_scenario(f"{task}_demo", override=f"{{seed: {seed}}}")
    cfg = getattr(scenario, task)
    layout = make_task_layout(task, cfg, seed)
    axis = np.asarray(TASKS[task].teleop_script(layout, cfg, scenario.teleop).contact_axis)
    engaged = np.arange(n) >= n // 2
    press = cfg.target_force * (1 + 0.2 * np.where(np.arange(n) % 2, 1.0, -1.0))
    wrench = np.zeros((n, 2, 6))
    wrench[:, 1, 3:] = np.where(engaged, press, 3 * cfg.target_force)[:, None] * axis  # off-contact: ignored
    pair = np.zeros((n, 6))
    pair[:, 2] = np.where(engaged, 2 * scenario.teleop.contact_threshold, 0.0)
    store = EpisodeStore(tmp_path / "demos.zarr", fields=FIELDS)
    store.write_episode(task, episode_id(0), {
        "time": 0.01 * np.arange(n), "wrench": wrench, "gripper": np.zeros((n, 2)),
        "object_contact_forces": pair, "keypoints_true": np.zeros((n, 3)), "task_state": np.zeros((n, 1))},
        attrs={"seed": seed, "scenario_yaml": yaml_dump_typed(scenario)})
    bench = load_benchmark("demonstration_force_error")
    (score,) = bench.demonstration_force_errors(str(tmp_path / "demos.zarr"), task, episodes=5)
    np.testing.assert_allclose(score["F_err"], 0.2, rtol=1e-9)
    np.testing.assert_allclose(score["contact_force_N"], cfg.target_force, rtol=1e-9)
