"""The MuJoCo plant: MuJoCo's dynamics, integration and kinematics of the Panda and the UR5
against the model's (adam's) and ModelPlant's."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="mujoco is not installed (pip install 'cogsym[robots]')")
pytest.importorskip("adam", reason="adam is not installed (pip install 'cogsym[robots]')")

from cogsym.compile.runtime import load  # noqa: E402
from cogsym.declare.barriers import ClassK, velocity_barrier  # noqa: E402
from cogsym.declare.params import Params  # noqa: E402
from cogsym.declare.registry import model_spec  # noqa: E402
from cogsym.declare.spec import ModelSpec  # noqa: E402
from cogsym.declare.urdf import UrdfArm, example_robot_urdf  # noqa: E402
from cogsym.errors import ParameterError  # noqa: E402
from cogsym.sim.mujoco_plant import MujocoPlant  # noqa: E402
from cogsym.sim.plants import ModelPlant  # noqa: E402
from cogsym.symbolic.model import build_model  # noqa: E402

#: M and bias, MuJoCo (CRBA, RNE) against adam's (CRBA, RNEA in CasADi SX), relative to the
#: largest entry: two evaluations of the same sums of O(10) products of link parameters and
#: trigonometric values, each rounding at ~1e-16 per operation (measured 2e-15); 1e-12
#: leaves that rounding a factor 500 yet fails on any modelling difference (gravity
#: 9.80665 instead of 9.81 gives 4e-4 in bias)
DYNAMICS_RTOL = 1e-12
#: one hold of 10 RK4 sub-steps (dt = 0.01): MuJoCo's RK4 and ModelPlant's RK4 of the same
#: ODE agree up to the rounding of the right-hand sides carried through 40 stages (measured
#: 3e-14 with |qd| up to ~10 rad/s at the end); a mistake in the masses is far above 1e-9
#: (the Panda's 15 g left finger left unscaled at mass_scale 1.3: 2e-3)
PATH_ATOL = 1e-9
#: p(q): two forward kinematics of the same chain (measured 4e-16 m)
FK_ATOL = 1e-12
N_STATES = 50
QD_MAX = 2.0  # rad/s

ARMS = {
    "panda": ("panda_description/urdf/panda.urdf", [f"panda_joint{i}" for i in range(1, 8)], "panda_hand_tcp"),
    "ur5": ("ur_description/urdf/ur5_robot.urdf",
            ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint"], "tool0"),
}


@pytest.fixture(scope="module", params=sorted(ARMS))
def loaded(request):
    urdf, joints, ee = ARMS[request.param]
    robot = UrdfArm.from_urdf(example_robot_urdf(urdf), joints, ee, name=request.param)
    # without the sampled-data margin: its Jacobian is most of the build time (5 s for the
    # Panda) and none of the Functions compared here depends on it
    params = Params.from_dict({"safety": {"sampled_data_margin": False}})
    spec = ModelSpec(request.param, robot, params, (velocity_barrier(2.0, ClassK.linear(5.0), slack_weight=1e4),))
    return load(build_model(spec), backend="casadi")


def random_states(loaded, rng, count):
    """``count`` states with q within the joint limits (continuous joints in [-pi, pi]), |qd| <= QD_MAX."""
    robot = loaded.model.spec.robot
    lo = np.maximum(np.array(robot.limits.lower), -np.pi)
    hi = np.minimum(np.array(robot.limits.upper), np.pi)
    n = robot.n
    return [np.concatenate([rng.uniform(lo, hi), rng.uniform(-QD_MAX, QD_MAX, n), rng.uniform(0.0, 1.0, 2)])
            for _ in range(count)]


def kinematics(loaded, x):
    return loaded["kinematics"](x=x)


def test_mass_matrix_and_bias_match_the_model(loaded):
    plant = MujocoPlant(loaded)
    worst_M = worst_b = 0.0
    for x in random_states(loaded, np.random.default_rng(1), N_STATES):
        M, bias = plant.mass_matrix_bias(x)
        k = kinematics(loaded, x)
        worst_M = max(worst_M, np.max(np.abs(M - k["M"])) / np.max(np.abs(k["M"])))
        worst_b = max(worst_b, np.max(np.abs(bias - k["bias"])) / np.max(np.abs(k["bias"])))
    print(f"{loaded.model.name}: max rel error M {worst_M:.2e}, bias {worst_b:.2e}")
    assert worst_M <= DYNAMICS_RTOL
    assert worst_b <= DYNAMICS_RTOL


def test_path_matches_model_plant_with_and_without_mass_scale(loaded):
    n = loaded.model.system.n
    rng = np.random.default_rng(2)
    x = random_states(loaded, rng, 1)[0]
    u = np.concatenate([rng.uniform(-10.0, 10.0, n), [rng.uniform(-0.5, 0.5)]])
    tau_h = rng.uniform(-2.0, 2.0, n)
    hold = (x, u, tau_h, 0.3, 0.6, 0.2, 0.01, 10)
    ours, theirs = MujocoPlant(loaded).path(*hold), ModelPlant(loaded).path(*hold)
    assert ours.shape == theirs.shape == (10, 2 * n + 2)
    err = np.max(np.abs(ours - theirs))
    scale = tuple(1.3 if i % 2 == 0 else 0.7 for i in range(n))
    ours_s, theirs_s = MujocoPlant(loaded, scale).path(*hold), ModelPlant(loaded, scale).path(*hold)
    err_s = np.max(np.abs(ours_s - theirs_s))
    moved = np.max(np.abs(ours_s - ours))
    print(f"{loaded.model.name}: max path error {err:.2e}, scaled {err_s:.2e}; scaled - unscaled {moved:.2e}")
    assert err <= PATH_ATOL
    assert err_s <= PATH_ATOL
    assert moved > 1e3 * PATH_ATOL  # the masses do change the path (so the check above can fail)


def test_end_effector_matches_the_model(loaded):
    plant = MujocoPlant(loaded)
    worst = 0.0
    for x in random_states(loaded, np.random.default_rng(3), N_STATES):
        worst = max(worst, np.max(np.abs(plant.end_effector(x) - kinematics(loaded, x)["p"])))
    print(f"{loaded.model.name}: max end-effector error {worst:.2e} m")
    assert worst <= FK_ATOL


def test_refuses_a_robot_not_from_a_urdf():
    planar = load(model_spec("paper_2link"), backend="casadi")
    with pytest.raises(ParameterError, match="URDF"):
        MujocoPlant(planar)
