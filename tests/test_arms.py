"""Real arms in closed loop (issue 13): the Panda in the paper's two scenarios.

The proposed CBF-QP keeps every hard barrier (the obstacle against both control spheres,
the joint limits, the joint speeds) non-negative at every sample and sub-step on cogsym's
own plant and on MuJoCo's (same controller, same seed), the nominal controller alone enters
the obstacle, and the two plants agree while no barrier acts.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("adam")
pytest.importorskip("mujoco")

from cogsym.compile.runtime import load  # noqa: E402
from cogsym.declare.registry import model_spec  # noqa: E402
from cogsym.sim.simulate import RunSpec, simulate  # noqa: E402
from cogsym.study.figures import arm_figure  # noqa: E402

#: the nominal controller alone (no barrier) on the two plants: both integrate the same dynamics
#: with RK4 at the same sub-steps (cogsym's plant_xdot, MuJoCo's own M and bias, equal to 2e-15
#: in tests/test_mujoco_plant.py), so the runs differ by round-off grown by the closed loop; 1e-8 rad
#: over 5 s leaves room for that and fails on a modelling difference (MuJoCo's gravity or a link's mass
#: off moved the dynamics by 4e-4 and the path by 2e-3 in the one-off checks noted in tests/test_mujoco_plant.py)
PLANTS_AGREE_RAD = 1e-8
#: seconds of each scenario run in the agreement check (the nominal tracks the same circle throughout)
AGREEMENT_T_S = 5.0


@pytest.fixture(scope="module")
def panda():
    spec = model_spec("panda")
    return spec, load(spec)


def _hard_min(tr) -> float:
    hard = np.array(tr.meta["hard"], bool)
    return float(min(np.min(tr["h"][:, hard]), np.min(tr["h_substep_min"][:, hard])))


def _obstacle_min(tr) -> float:
    obs = [i for i, name in enumerate(tr.meta["barriers"]) if name.startswith("obs")]
    return float(np.min(tr["h_substep_min"][:, obs]))


@pytest.mark.parametrize("scenario", ["disturbance", "fault"])
def test_panda_proposed_is_safe_on_both_plants_and_the_nominal_is_not(panda, scenario, tmp_path):
    spec, loaded = panda
    own = simulate(loaded, spec.params, RunSpec(scenario, "proposed"))
    mj = simulate(loaded, spec.params, RunSpec(scenario, "proposed", plant="mujoco"))
    nominal = simulate(loaded, spec.params, RunSpec(scenario, "no-cbf"))
    assert mj.meta["plant"] == "mujoco" and mj.meta["loop"] == "python" and own.meta["plant"] == "model"
    for tr in (own, mj):
        assert _hard_min(tr) >= 0.0, f"{tr.meta['plant']}: a hard barrier went below zero ({_hard_min(tr):g})"
    assert _obstacle_min(nominal) < 0.0, "the nominal controller alone should enter the obstacle"
    path = arm_figure({"proposed": own, "proposed, MuJoCo": mj, "no-cbf": nominal}, tmp_path / "panda.png")
    assert path.stat().st_size > 10_000


def test_panda_plants_agree_while_no_barrier_acts(panda):
    spec, loaded = panda
    params = spec.params.override(sim={"T_total_s": AGREEMENT_T_S})
    own = simulate(loaded, params, RunSpec("disturbance", "no-cbf"), loop="python")
    mj = simulate(loaded, params, RunSpec("disturbance", "no-cbf", plant="mujoco"))
    gap = float(np.max(np.abs(own["q"] - mj["q"])))
    assert gap <= PLANTS_AGREE_RAD, f"the plants' joint paths differ by {gap:g} rad"
    assert float(np.max(np.abs(own["q"][-1] - own["q"][0]))) > 0.05  # the arm did move
