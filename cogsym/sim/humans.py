"""Human-torque models as declarations: each respects ||tau_h(t)||_2 <= tau_h_max.

=============  ==========================================================================
``sine``       per joint a sum of seeded sinusoids, scaled so the largest ||tau_h|| over the
               samples equals the bound (the paper's "bounded randomness"; the default)
``worst-case`` at each sample, the torque in the ball that most decreases the last psi of
               the most critical hard barrier, held over the sample:
               tau_h = -tau_h_max Ld_i / ||Ld_i||, Ld_i = Ld psi_{r-1} of row i, where i
               minimises (delta_i - residual_i) / ||Ld_i|| (how much human torque, in N m, the
               row can still take: delta_i = ||Ld_i|| tau_h_max is what its margin covers,
               -residual_i = b_i - a_i u what the input leaves, for the row as the step
               enforced it: its binding margin row when it has one, so a row with margins
               counts as more critical); zero when no hard row feels the human (every
               Ld_i = 0) or the bound is 0
``bang-bang``  the bound along a seeded sign vector, tau_h = tau_h_max s / sqrt(n),
               s in {-1, 1}^n redrawn at seeded switching times (exponential gaps of mean
               ``scenario.human_switch_mean_s``)
``noise``      white Gaussian noise per joint through a 4th-order Butterworth low-pass at
               ``scenario.human_noise_cutoff_hz``, scaled so the largest ||tau_h|| is the bound
``impulse``    pulses of length ``scenario.human_pulse_s`` at the bound along a seeded unit
               direction, at exponential gaps of mean ``scenario.human_pulse_gap_mean_s``;
               zero in between
=============  ==========================================================================

Every family but ``worst-case`` is a series fixed before the run (:func:`human_series`);
``worst-case`` is state feedback, computed from the model's ``human_directions`` Function
by :class:`WorstCaseHuman` in the Python loop and by ``worst_human`` in the generated C
loop (:mod:`cogsym.codegen.step`).
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from cogsym.compile.runtime import LoadedModel
from cogsym.declare.params import Params
from cogsym.errors import ParameterError

HUMANS = ("sine", "worst-case", "bang-bang", "noise", "impulse")
#: families computed from the state at each sample (the others are series)
FEEDBACK_HUMANS = ("worst-case",)


def check_human(name: str) -> None:
    if name not in HUMANS:
        raise ParameterError(f"human = {name!r} (--human): expected one of {', '.join(HUMANS)}")


def _scale_to_bound(raw: np.ndarray, tau_h_max: float) -> np.ndarray:
    peak = float(np.max(np.linalg.norm(raw, axis=1))) if raw.size else 0.0
    return raw * (tau_h_max / peak) if peak > 0 else np.zeros_like(raw)


def _sine(params: Params, t, n, tau_h_max, rng) -> np.ndarray:
    s = params.scenario
    k = int(s.tau_h_harmonics)
    amp = rng.uniform(0.2, 1.0, (n, k))
    freq = rng.uniform(0.05, s.tau_h_max_freq_hz, (n, k))
    phase = rng.uniform(0.0, 2 * np.pi, (n, k))
    raw = np.einsum("jk,tjk->tj", amp, np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None]))
    return _scale_to_bound(raw, tau_h_max)


def _event_index(t: np.ndarray, mean_gap: float, rng) -> np.ndarray:
    """For each sample, the index of the last seeded event (exponential gaps) at or before it."""
    horizon = float(t[-1]) if len(t) else 0.0
    times = [0.0]
    while times[-1] <= horizon:
        times.append(times[-1] + rng.exponential(mean_gap))
    return np.searchsorted(np.array(times), t, side="right") - 1, np.array(times)


def _bang_bang(params: Params, t, n, tau_h_max, rng) -> np.ndarray:
    idx, times = _event_index(t, params.scenario.human_switch_mean_s, rng)
    signs = rng.choice([-1.0, 1.0], size=(len(times), n))
    return tau_h_max * signs[idx] / np.sqrt(n)


def _noise(params: Params, t, n, tau_h_max, rng) -> np.ndarray:
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    nyquist = 0.5 / dt
    cutoff = min(params.scenario.human_noise_cutoff_hz, 0.9 * nyquist)
    sos = signal.butter(4, cutoff / nyquist, output="sos")
    white = rng.standard_normal((len(t), n))
    return _scale_to_bound(signal.sosfilt(sos, white, axis=0), tau_h_max)


def _impulse(params: Params, t, n, tau_h_max, rng) -> np.ndarray:
    s = params.scenario
    _, starts = _event_index(t, s.human_pulse_gap_mean_s, rng)
    starts = starts[1:]  # no pulse at t = 0
    dirs = rng.standard_normal((len(starts), n))
    dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-300)
    out = np.zeros((len(t), n))
    for start, d in zip(starts, dirs):
        out[(t >= start) & (t < start + s.human_pulse_s)] = tau_h_max * d
    return out


_SERIES = {"sine": _sine, "bang-bang": _bang_bang, "noise": _noise, "impulse": _impulse}


def human_series(name: str, params: Params, t: np.ndarray, n: int, tau_h_max: float, seed: int) -> np.ndarray:
    """The seeded torque (N, n) of a series family; zeros for a feedback family (computed in the loop)."""
    check_human(name)
    if name in FEEDBACK_HUMANS:
        return np.zeros((len(t), n))
    return _SERIES[name](params, np.asarray(t, float), n, float(tau_h_max), np.random.default_rng(seed))


class WorstCaseHuman:
    """The ``worst-case`` family in the Python loop (module docstring)."""

    def __init__(self, loaded: LoadedModel, tau_h_max: float):
        self._dirs = loaded["human_directions"].bind()
        self.hard = np.array([d.barrier.hard for d in loaded.model.derived])
        self.tau_h_max = float(tau_h_max)

    def torque(self, x: np.ndarray, alpha: float, delta: np.ndarray, residual: np.ndarray) -> np.ndarray:
        d = self._dirs
        d.inputs["x"][:] = x
        d.inputs["alpha"][:] = alpha
        d()
        Ld = d.outputs["Ld"]
        return worst_case_torque(Ld, self.hard, delta, residual, self.tau_h_max)


def worst_case_torque(Ld: np.ndarray, hard: np.ndarray, delta: np.ndarray, residual: np.ndarray,
                      tau_h_max: float) -> np.ndarray:
    """-tau_h_max Ld_i / ||Ld_i|| for the most critical hard row i (module docstring)."""
    norms = np.linalg.norm(Ld, axis=1)
    usable = hard & (norms > 0)
    if not usable.any():
        return np.zeros(Ld.shape[1])
    crit = np.where(usable, (delta - residual) / np.where(usable, norms, 1.0), np.inf)
    i = int(np.argmin(crit))
    return -tau_h_max * Ld[i] / norms[i]
