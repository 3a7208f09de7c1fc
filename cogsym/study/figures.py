"""Figures 1-8 of the paper's Section 4, drawn from trajectories (PNG).

Each function takes trajectories keyed by method (``runs[method]``) of one
scenario and writes one PNG; the captions follow the paper's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from cogsym.files import atomic_open
from cogsym.interrupts import held
from cogsym.sim.trajectory import Trajectory
from cogsym.study.metrics import barrier_groups, true_runs

COLORS = {"proposed": "tab:blue", "fixed-weight": "tab:green", "no-cbf": "tab:red", "mpc": "tab:purple", "mpc-rti": "tab:pink"}


def _shade(ax, tr: Trajectory) -> None:
    t = tr["t"]
    for a, b in true_runs(tr["disturbed"]):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="0.85", zorder=0)


def save_figure(fig, path: Path) -> Path:
    """Write ``fig`` to ``path`` atomically (the format from its suffix).

    Figures are ``matplotlib.figure.Figure`` objects, not pyplot's: nothing global (no
    backend switch, no figure registry) is touched, so importing cogsym changes nothing.

    A Ctrl-C while the figure is drawn is held until the draw ends (:func:`cogsym.interrupts.held`)
    and then raised, which removes the part-written file: an interrupt that arrives while one of
    matplotlib's compiled transforms converts its arguments would otherwise come out as a TypeError
    from inside matplotlib, not as an interrupt."""
    fig.tight_layout()
    with atomic_open(path, "wb") as fh, held():
        fig.savefig(fh, dpi=110, format=Path(path).suffix.lstrip(".") or "png")
    return path


def subplots(*args, figsize, **kwargs):
    """``(fig, axes)`` like ``pyplot.subplots``, on a Figure that pyplot does not manage."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kwargs)


def fig1_paths(runs: dict[str, Trajectory], path: Path, title: str = "Fig. 1: end-effector paths") -> Path:
    """Figure 1: end-effector paths in task space with the obstacle disk."""
    fig, ax = subplots(figsize=(6, 5.5))
    any_tr = next(iter(runs.values()))
    prm = any_tr.meta["params"]["safety"]
    for c in prm["obstacles_m"]:
        ax.add_patch(Circle(c, prm["d_safe_m"], color="0.6", alpha=0.5, label="obstacle (d_safe)"))
        ax.plot(*c, "kx")
    ax.plot(*any_tr["p_d"].T, "k--", lw=1, label="reference")
    for m, tr in runs.items():
        ax.plot(*tr["p"].T, color=COLORS.get(m), lw=1.2, label=m)
    ax.plot(*any_tr["p"][0], "ko", ms=4, label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{title} ({any_tr.meta['scenario']})")
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    ax.legend(uniq.values(), uniq.keys(), fontsize=8, loc="best")
    return save_figure(fig, path)


def fig2_human_torque(tr: Trajectory, path: Path) -> Path:
    """Figure 2: the bounded human torque, its norm and the bound."""
    fig, ax = subplots(figsize=(7, 3.2))
    t, th = tr["t"], tr["tau_h"]
    for j in range(th.shape[1]):
        ax.plot(t, th[:, j], lw=1, label=f"tau_h{j + 1}")
    ax.plot(t, np.linalg.norm(th, axis=1), "k", lw=0.8, label="||tau_h||")
    ax.axhline(tr.meta["tau_h_max_Nm"], color="r", ls="--", lw=0.8, label="tau_h,max")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("N m")
    ax.set_title("Fig. 2: bounded human input disturbance")
    ax.legend(fontsize=8, ncol=4)
    return save_figure(fig, path)


def fig3_barriers(runs: dict[str, Trajectory], path: Path) -> Path:
    """Figure 3: the safety functions h_obs, h_v, h_A per method."""
    fig, axes = subplots(3, 1, figsize=(7, 7), sharex=True)
    for ax, key, label in zip(axes, ("h_obs", "h_v", "h_A"), ("h_obs [m^2]", "h_v [rad^2/s^2]", "h_A")):
        for m, tr in runs.items():
            ax.plot(tr["t"], tr[key], color=COLORS.get(m), lw=1, label=m)
        ax.axhline(0.0, color="k", lw=0.6)
        _shade(ax, next(iter(runs.values())))
        ax.set_ylabel(label)
    axes[0].legend(fontsize=8)
    axes[0].set_title("Fig. 3: safety functions (grey: cognitive disturbance)")
    axes[-1].set_xlabel("t [s]")
    return save_figure(fig, path)


def fig4_authority(tr: Trajectory, path: Path, title: str = "Fig. 4: cognition and authority allocation") -> Path:
    """Figures 4 and 7: alpha with alpha_d and P (top), attention and trust (bottom)."""
    fig, (a1, a2) = subplots(2, 1, figsize=(7, 5.5), sharex=True)
    t = tr["t"]
    prm = tr.meta["params"]["authority"]
    a1.plot(t, tr["alpha"], "tab:blue", label="alpha")
    a1.plot(t, tr["alpha_d"], "tab:blue", ls=":", label="alpha_d")
    a1.plot(t, tr["P"], "tab:orange", label="P")
    for lvl, nm in ((prm["P1"], "P1"), (prm["P2"], "P2"), (prm["eps"], "eps")):
        a1.axhline(lvl, color="0.5", ls="--", lw=0.7)
        a1.text(t[-1], lvl, f" {nm}", va="center", fontsize=7)
    a1.set_ylim(0, 1.05)
    a1.legend(fontsize=8, ncol=3)
    a1.set_title(title)
    a2.plot(t, tr["A"], "tab:green", label="attention A")
    a2.plot(t, tr["T"], "tab:red", label="trust T")
    a2.axhline(tr.meta["params"]["safety"]["A_min"], color="tab:green", ls="--", lw=0.7, label="A_min")
    a2.set_ylim(0, 1.05)
    a2.legend(fontsize=8, ncol=3)
    a2.set_xlabel("t [s]")
    for ax in (a1, a2):
        _shade(ax, tr)
    return save_figure(fig, path)


def fig5_torques(runs: dict[str, Trajectory], path: Path) -> Path:
    """Figure 5: the robot torques tau_r per joint and method."""
    n = next(iter(runs.values()))["tau_r"].shape[1]
    fig, axes = subplots(n, 1, figsize=(7, 2.6 * n), sharex=True)
    for j, ax in enumerate(np.atleast_1d(axes)):
        for m, tr in runs.items():
            ax.plot(tr["t"], tr["tau_r"][:, j], color=COLORS.get(m), lw=0.9, label=m)
        _shade(ax, next(iter(runs.values())))
        ax.set_ylabel(f"tau_r{j + 1} [N m]")
    np.atleast_1d(axes)[0].legend(fontsize=8)
    np.atleast_1d(axes)[0].set_title("Fig. 5: joint control input (robot torque)")
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    return save_figure(fig, path)


def fig6_tracking(runs: dict[str, Trajectory], path: Path) -> Path:
    """Figure 6: joint position tracking error ||q - q_d||."""
    fig, ax = subplots(figsize=(7, 3.2))
    for m, tr in runs.items():
        ax.plot(tr["t"], np.linalg.norm(tr["q"] - tr["q_d"], axis=1), color=COLORS.get(m), lw=1, label=m)
    _shade(ax, next(iter(runs.values())))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("||q - q_d|| [rad]")
    ax.set_title("Fig. 6: joint position tracking error")
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def fig8_metrics(table: dict[str, dict[str, float]], path: Path) -> Path:
    """Figure 8: (A) AAE and CCI, (B) CSPI, (C) CSPI_final per method."""
    methods = list(table)
    fig, axes = subplots(1, 3, figsize=(11, 3.6))
    x = np.arange(len(methods))
    axes[0].bar(x - 0.2, [table[m]["AAE"] for m in methods], 0.4, label="AAE")
    axes[0].bar(x + 0.2, [table[m]["CCI"] for m in methods], 0.4, label="CCI")
    axes[0].legend(fontsize=8)
    axes[0].set_title("(A) AAE and CCI")
    for ax, key, ttl in ((axes[1], "CSPI", "(B) CSPI"), (axes[2], "CSPI_final", "(C) CSPI_final")):
        vals = [table[m][key] for m in methods]
        ax.bar(x, vals, color=[COLORS.get(m) for m in methods])
        for xi, v in zip(x, vals):
            ax.text(xi, v, f"{v:.3f}", ha="center", va="bottom", fontsize=8)
        ax.set_title(ttl)
    for ax in axes:
        ax.set_xticks(x, methods, fontsize=8)
    fig.suptitle("Fig. 8: safety-performance trade-off indices (disturbance scenario)")
    return save_figure(fig, path)


def arm_figure(runs: dict[str, Trajectory], path: Path, title: str = "arm in 3-D") -> Path:
    """An arm in 3-D (a URDF model): the end-effector path in the x-y and x-z projections with
    the obstacle spheres (radius d_safe) and the reference, every hard barrier's minimum over
    the sub-steps, and the authority alpha. ``runs`` maps a label (a method, a plant) to its run."""
    fig, axes = subplots(2, 2, figsize=(11, 8.5))
    any_tr = next(iter(runs.values()))
    prm = any_tr.meta["params"]["safety"]
    colors = iter(["tab:blue", "tab:orange", "tab:red", "tab:green", "tab:purple", "tab:brown"])
    for ax, (i, j) in zip(axes[0], ((0, 1), (0, 2))):
        for c in prm["obstacles_m"]:
            ax.add_patch(Circle((c[i], c[j]), prm["d_safe_m"], color="0.6", alpha=0.5, label="obstacle"))
        ax.plot(any_tr["p_d"][:, i], any_tr["p_d"][:, j], "k--", lw=1, label="reference")
        for label, tr in runs.items():
            ax.plot(tr["p"][:, i], tr["p"][:, j], lw=1.1, label=label, color=COLORS.get(label))
        ax.set_aspect("equal")
        ax.set_xlabel("xyz"[i] + " [m]")
        ax.set_ylabel("xyz"[j] + " [m]")
        ax.set_title(f"end effector, {'xyz'[i]}-{'xyz'[j]} view")
    handles, labels = axes[0][0].get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    axes[0][0].legend(uniq.values(), uniq.keys(), fontsize=8)
    ax = axes[1][0]
    for label, tr in runs.items():
        color = COLORS.get(label) or next(colors)
        hard = tr.hard
        groups = [(words, idx[hard[idx]]) for words, idx in barrier_groups(tr) if np.any(hard[idx])]
        for (words, idx), ls in zip(groups, ("-", ":", "--", "-.", (0, (1, 3)))):
            ax.plot(tr["t"], tr["h_substep_min"][:, idx].min(axis=1), lw=0.9, color=color, ls=ls,
                    label=f"{label}: {words}" + (f" (least of {len(idx)})" if len(idx) > 1 else ""))
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.set_xlabel("t [s]")
    ax.set_title("hard barriers by kind (least over sub-steps)")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    _shade(ax, any_tr)
    ax = axes[1][1]
    for label, tr in runs.items():
        ax.plot(tr["t"], tr["alpha"], lw=1.0, label=label, color=COLORS.get(label))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("alpha")
    ax.set_title("authority")
    ax.legend(fontsize=8)
    _shade(ax, any_tr)
    fig.suptitle(title)
    return save_figure(fig, path)


#: the height of a figure of one run's barriers is capped (inches)
MAX_HEIGHT_IN = 8.5


def run_barriers(tr: Trajectory, path: Path, label: str | None = None) -> Path:
    """:func:`barrier_figure` of one run, written to ``path``."""
    return save_figure(barrier_figure(tr, label or tr.meta.get("label", Path(path).stem)), path)


def barrier_figure(tr: Trajectory, label: str) -> Figure:
    """One run's barriers, one panel per kind (:func:`~cogsym.study.metrics.barrier_groups`): the
    least h of the kind at the samples and its least minimum over the sub-steps between them (hard
    barriers must stay >= 0; a panel of soft ones is dashed), its title naming the barrier that went
    lowest, when and how far; the legend outside the data, the height at most :data:`MAX_HEIGHT_IN`."""
    names, hard = tr.meta["barriers"], tr.meta.get("hard", [True] * len(tr.meta["barriers"]))
    groups = barrier_groups(tr)
    fig, axes = subplots(len(groups), 1, figsize=(9, min(1.9 * len(groups) + 0.8, MAX_HEIGHT_IN)), sharex=True,
                         squeeze=False)
    t = tr["t"]
    for ax, (words, idx) in zip(axes[:, 0], groups):
        H, Hs = tr["h"][:, idx], tr["h_substep_min"][:, idx]
        soft = not any(hard[i] for i in idx)
        ax.plot(t, H.min(axis=1), lw=1, ls="--" if soft else "-", label="at the samples")
        ax.plot(t, Hs.min(axis=1), lw=0.7, color="tab:red", alpha=0.7, label="min between samples")
        ax.axhline(0.0, color="k", lw=0.6)
        _shade(ax, tr)
        k, j = np.unravel_index(np.argmin(np.where(np.isfinite(Hs), Hs, np.inf)), Hs.shape)
        worst = f"lowest {names[idx[j]]}: {Hs[k, j]:.3g} at t = {t[k]:.2f} s"
        ax.set_ylabel(words if len(idx) == 1 else f"{words}\n(least of {len(idx)})", fontsize=8)
        ax.set_title(f"{words}{' (soft)' if soft else ''}: {worst}", fontsize=8, loc="left")
    axes[0, 0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle(f"barriers: {label} (grey: cognitive disturbance)", fontsize=9)
    axes[-1, 0].set_xlabel("t [s]")
    return fig


def run_figures(tr: Trajectory, out_dir: Path, stem: str | None = None) -> list[Path]:
    """The figures of one run (``cogsym plot``) into ``out_dir``: ``<stem>_path.png`` (the end
    effector's path with the obstacles; two projections for a 3-D arm), ``<stem>_barriers.png``
    (:func:`run_barriers`), ``<stem>_authority.png`` (alpha, P, attention, trust),
    ``<stem>_torques.png`` (tau_r per joint) and ``<stem>_human.png`` (tau_h and its bound)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = stem or tr.meta.get("label") or f"{tr.meta['scenario']}_{tr.meta['method']}"
    runs = {tr.meta["method"]: tr}
    path = out_dir / f"{stem}_path.png"
    planar = tr["p"].shape[1] == 2
    return [
        fig1_paths(runs, path, title="end-effector path") if planar else arm_figure(runs, path, title=stem),
        run_barriers(tr, out_dir / f"{stem}_barriers.png", stem),
        fig4_authority(tr, out_dir / f"{stem}_authority.png", title=f"authority: {stem}"),
        fig5_torques(runs, out_dir / f"{stem}_torques.png"),
        fig2_human_torque(tr, out_dir / f"{stem}_human.png"),
    ]
