"""Each shipped reflex in the loop, past gate arming and into contact, on a held-out seed: the
properties the first shipped reflexes lacked, measured where they matter.

- finding 1 (the gate's load setting) is tested in test_gate_in_the_loop.py;
- finding 2: the Phase II spring stays a restoring spring at the contact operating points —
  with x_reflex = the chunk's target − Δx(p) and F_ref(p), the arm's translational stiffness
  S = K(I + ∂Δx/∂p) − g ∂F_ref/∂p (K = k_min + (k_max − k_min)Φ_K) has a positive definite
  symmetric part (an x_reflex that followed the measured pose, ∂Δx/∂p = −I, would leave none);
- finding 3: no wrench and no velocity reach the reflex (its contract's feedback);
- finding 4: F_ref ≈ 0 where the gate is off;
- and the episode reaches ≥ 3 s of g > 0.9 on the contact arm with no safe stop.
"""

import numpy as np
import pytest
import torch

from unireflex_drake.checkpoints import checkpoint_path, reflex_checkpoint_path
from unireflex_drake.networks.checkpoint import load_checkpoint
from unireflex_drake.networks.reflex_checkpoint import load_reflex
from unireflex_drake.networks.reflex_feedback import feedback_slices
from unireflex_drake.networks.reflex_gru import REFLEX_SLICES
from unireflex_drake.evaluation import evaluate_episode_log
from unireflex_drake.scenario import load_scenario

# (task, held-out seed) per backbone: an episode that reaches sustained contact.
EPISODES = {"dp": ("wipe_incline", 2003), "flow": ("wipe_incline", 2005), "wam": ("wipe_incline", 2005)}
PORTS = ("right_gate/gate", "left_gate/gate", "gru_reflex/feedback", "gru_reflex/hidden_state",
         "chunk_policy/z", "chunk_policy/chunk_count", "gru_reflex/right.F_ref",
         "gru_reflex/left.F_ref", "right.safety_status", "left.safety_status")


@pytest.fixture(scope="module", params=sorted(EPISODES))
def rollout(request):
    torch.manual_seed(0)
    kind = request.param
    task, seed = EPISODES[kind]
    backbone = load_checkpoint(checkpoint_path(kind))
    reflex = load_reflex(reflex_checkpoint_path(kind), backbone)
    scenario = load_scenario(f"{task}_demo", override=f"{{seed: {seed}, duration: 12.0}}")
    log = evaluate_episode_log(scenario, backbone, reflex, ports=PORTS)
    return kind, scenario, reflex, log


def test_no_wrench_or_velocity_reaches_the_reflex(rollout):
    _, _, reflex, _ = rollout
    names = [name for name, _ in reflex.contract["feedback"]]
    assert names == ["left.tcp_pose", "right.tcp_pose", "left.gate", "right.gate"]
    assert not any("wrench" in n or "velocity" in n for n in names)


def test_the_reflex_reaches_contact_without_a_safe_stop(rollout):
    _, _, _, log = rollout
    assert log.status == "ok" and all(r is None for r in log.safety.values()), log.events
    t = log.arrays["time"]
    dt = float(np.median(np.diff(t)))
    assert dt * np.count_nonzero(log.arrays["right_gate/gate"][:, 0] > 0.9) >= 3.0


def test_F_ref_is_zero_where_the_gate_is_off(rollout):
    _, _, _, log = rollout
    for arm in ("left", "right"):
        off = log.arrays[f"{arm}_gate/gate"][:, 0] == 0.0
        armed = log.arrays["time"] > 0.5  # the GRU's first outputs are all zero anyway
        F = np.linalg.norm(log.arrays[f"gru_reflex/{arm}.F_ref"][off & armed], axis=1)
        assert F.mean() < 1.0 and np.percentile(F, 95) < 2.0, (arm, F.mean())


def test_the_phase_two_spring_stays_restoring_at_the_contact_operating_points(rollout):
    _, scenario, reflex, log = rollout
    vic = scenario.controllers.vic
    columns = feedback_slices()
    a = log.arrays
    contact = np.flatnonzero((a["right_gate/gate"][:, 0] > 0.99) & (np.arange(len(a["time"])) > 0))
    assert len(contact) > 50
    chunk_start = {}  # the fast step index within its chunk, from chunk_count changes
    step = np.zeros(len(a["time"]), int)
    for i in range(1, len(a["time"])):
        step[i] = 0 if a["chunk_policy/chunk_count"][i, 0] != a["chunk_policy/chunk_count"][i - 1, 0] else step[i - 1] + 1
    worst = np.inf
    for i in contact[:: max(1, len(contact) // 25)]:
        z = torch.tensor(a["chunk_policy/z"][i], dtype=torch.float32).view(1, reflex.horizon, reflex.latent_dim)
        h = torch.tensor(a["gru_reflex/hidden_state"][i - 1], dtype=torch.float32)[None]
        e = torch.tensor(a["gru_reflex/feedback"][i], dtype=torch.float32)[None].requires_grad_(True)
        out, _ = reflex.step(z, e, torch.tensor([int(step[i])]), h)
        sl = REFLEX_SLICES["right"]
        position = list(range(columns["right.tcp_pose"].start, columns["right.tcp_pose"].start + 3))
        jac = {}
        for field in ("delta_x", "F_ref"):
            rows = [torch.autograd.grad(out[0, sl[field]][k], e, retain_graph=True)[0][0, position]
                    for k in range(3)]
            jac[field] = torch.stack(rows).numpy()  # (3, 3): ∂field/∂p
        phi = out[0, sl["Phi_K"]].detach().numpy()
        K = np.diag(vic.k_min + (vic.k_max - vic.k_min) * phi)
        S = K @ (np.eye(3) + jac["delta_x"]) - jac["F_ref"]
        worst = min(worst, np.linalg.eigvalsh(0.5 * (S + S.T)).min() / K.diagonal().min())
    assert worst > 0.5, worst  # at least half the VIC's own stiffness restores, in every direction
