"""Plots people would rather look at than read."""

import io
import textwrap

import matplotlib

matplotlib.use("Agg")  # headless: files only
import matplotlib.pyplot as plt  # noqa: E402

from .io import atomic_write_bytes  # noqa: E402
from .station.bimanual_station import ARMS  # noqa: E402
from .teleop.demonstration import PHASE_II, Demonstration  # noqa: E402


def plot_demonstration_forces(demo: Demonstration, path) -> None:
    """Measured normal force vs the F_intent label over time (top), the contact arm's
    master–slave mismatch along the contact normal (bottom); Phase II shaded. Written atomically to `path` (PNG/SVG)."""
    t = demo.times
    phase2 = demo.phase == PHASE_II
    fig, (ax_f, ax_x) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True,
                                     gridspec_kw={"height_ratios": [2, 1]})
    for ax in (ax_f, ax_x):
        if phase2.any():
            ax.axvspan(t[phase2][0], t[phase2][-1], color="tab:orange", alpha=0.12,
                       label="Phase II (contact)")
    ax_f.plot(t, demo.contact_normal_force(), color="tab:blue", lw=1.4,
              label="measured normal force (wrist F/T)")
    ax_f.plot(t, demo.intent_normal_force(), color="tab:red", lw=1.2, ls="--",
              label=r"$F_\mathrm{intent} = K_\mathrm{virtual}\,\Delta x$ (normal)")
    ax_f.set_ylabel("normal contact force [N]")
    s = demo.summary()
    variables = textwrap.fill(", ".join(f"{k} {v:.1f}" for k, v in demo.info.items()), 110)
    ax_f.set_title(f"teleoperation: r = {s['intent_vs_measured_correlation_phase_II']:.3f} "
                   f"(measured vs intent) over Phase II\n{variables}", fontsize=9)
    ax_f.legend(loc="upper left", fontsize=8)
    ax_f.grid(alpha=0.3)
    arm = ARMS.index(demo.contact_arm)
    ax_x.plot(t, -1e3 * (demo.arrays["delta_x"][:, arm] @ demo.contact_axis), color="tab:green",
              lw=1.2)
    ax_x.set_ylabel(rf"{demo.contact_arm} $\Delta x \cdot (-n)$ [mm]")
    ax_x.set_xlabel("time [s]")
    ax_x.grid(alpha=0.3)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format=str(path).rsplit(".", 1)[-1], dpi=120)
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())


def plot_force_tracking(logs, arm: str = "right", title: str = "", path=None):
    """Force tracking, one column per rollout log (``notebook_helpers.record_signals`` with
    ``{arm}.wrench``, and for UniReflex ``gru_reflex/{arm}.F_ref`` and ``{arm}_vic/gate``): rows
    Fx, Fy, Fz of the force the arm exerts (−wrench) and the reflex's reference F_ref where g > 0,
    and the gate. Each title carries F-err (paper Eq. 8) over g > 0.5. Returns the figure (saved
    atomically to `path` if given)."""
    import numpy as np

    from .force_metrics import exerted_force, force_error

    fig, axes = plt.subplots(4, len(logs), figsize=(5.5 * len(logs), 8), sharex=True, sharey="row",
                             squeeze=False)
    for col, (name, log) in enumerate(logs.items()):
        t, measured = log["time"], exerted_force(log[f"{arm}.wrench"])
        reference, gate = log.get(f"gru_reflex/{arm}.F_ref"), log.get(f"{arm}_vic/gate")
        g = np.zeros(len(t)) if gate is None else gate[:, 0]
        engaged = g > 0.5
        header = name
        if reference is not None and engaged.any():
            header += f": F-err {force_error(measured, reference, engaged):.2f} over g > 0.5"
        for i, axis in enumerate("xyz"):
            ax = axes[i, col]
            ax.plot(t, measured[:, i], color="tab:blue", lw=1.1, label="measured (exerted)")
            if reference is not None:
                ax.plot(t, np.where(g > 0, reference[:, i], np.nan), color="tab:red", lw=1.1, ls="--",
                        label="reference F_ref (g > 0)")
            ax.set_ylabel(f"F{axis} [N]")
            ax.grid(alpha=0.3)
        axes[3, col].plot(t, g, color="k", lw=1.2)
        axes[3, col].set(ylabel="gate g", xlabel="time [s]", ylim=(-0.05, 1.05))
        axes[0, col].set_title(header, fontsize=10)
        axes[0, col].legend(fontsize=8, loc="upper left")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        buffer = io.BytesIO()
        fig.savefig(buffer, format=str(path).rsplit(".", 1)[-1], dpi=120)
        atomic_write_bytes(path, buffer.getvalue())
    return fig
