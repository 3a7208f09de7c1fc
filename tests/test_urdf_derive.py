"""An arm from its URDF alone (cogsym.declare.derive): what is refused, what is derived.

Layer 1: each URDF cogsym cannot take is refused by name before anything is derived or built;
the sphere cover contains the geometry it covers. Layer 2: the derived choices of a small
synthetic arm (joints, limits, home inside the limits, a reachable task, spheres on every
moving link), and the same path for the registered arms. Layer 3: three arms of
example-robot-data that no other test names, declared from their URDF and end-effector frame
alone, against Pinocchio's mass matrix and gravity.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cogsym.declare.derive import cover, derive_arm
from cogsym.declare.urdf_tree import check_urdf
from cogsym.errors import ModelError, ParameterError

BOX = '<collision><origin xyz="0 0 {h}"/><geometry><box size="0.06 0.06 {l}"/></geometry></collision>'
INERTIAL = ('<inertial><origin xyz="0 0 {h}"/><mass value="{m}"/>'
            '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.002"/></inertial>')


def arm_urdf(*, links: int = 3, extra: str = "", joint_type: str = "revolute", limit: str | None = None,
             drop_inertial: int | None = None, base_joint: str = "fixed") -> str:
    """A serial arm: world -(base_joint)- base - joint1 - link1 - ... with 0.3 m links along z."""
    parts = ['<robot name="toy">', '<link name="world"/>', '<link name="base">' + BOX.format(h=0.05, l=0.1) + "</link>",
             f'<joint name="mount" type="{base_joint}"><parent link="world"/><child link="base"/></joint>']
    parent = "base"
    for i in range(1, links + 1):
        inertial = "" if drop_inertial == i else INERTIAL.format(h=0.15, m=1.0 / i)
        parts.append(f'<link name="link{i}">{inertial}{BOX.format(h=0.15, l=0.3)}</link>')
        axis = "0 0 1" if i == 1 else "0 1 0"
        lim = limit if limit is not None else '<limit lower="-2.5" upper="2.5" velocity="2.0" effort="40"/>'
        parts.append(f'<joint name="joint{i}" type="{joint_type if i == 2 else "revolute"}">'
                     f'<origin xyz="0 0 {0.1 if i == 1 else 0.3}"/><parent link="{parent}"/><child link="link{i}"/>'
                     f'<axis xyz="{axis}"/>{lim}</joint>')
        parent = f"link{i}"
    parts.append('<link name="tool"/>')
    parts.append(f'<joint name="tool_joint" type="fixed"><origin xyz="0 0 0.3"/><parent link="{parent}"/>'
                 '<child link="tool"/></joint>')
    parts.append(extra)
    parts.append("</robot>")
    return "\n".join(parts)


def write(tmp_path: Path, text: str, name: str = "toy.urdf") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# layer 1: refused by name ------------------------------------------------------------------------
BAD = {
    "floating base": (dict(base_joint="floating"), ["joint 'mount'", "floating", "fixed-base"]),
    "missing inertial": (dict(drop_inertial=2), ["link 'link2'", "<inertial>"]),
    "missing limit": (dict(limit=""), ["joint 'joint1'", "<limit>"]),
    "missing effort": (dict(limit='<limit lower="-1" upper="1" velocity="2"/>'), ["joint 'joint1'", "effort", "missing"]),
    "zero velocity": (dict(limit='<limit lower="-1" upper="1" velocity="0" effort="5"/>'), ["joint 'joint1'", "velocity"]),
    "prismatic in the chain": (dict(joint_type="prismatic"), ["joint 'joint2'", "prismatic"]),
    "closed chain": (dict(extra='<joint name="loop" type="fixed"><parent link="link1"/><child link="link3"/></joint>'),
                     ["link 'link3'", "closed chain", "'loop'"]),
    "mesh not there": (dict(extra='<link name="deco">' + INERTIAL.format(h=0, m=0.1) + '<collision><geometry>'
                                  '<mesh filename="meshes/gone.stl"/></geometry></collision></link><joint name="deco_joint" type="fixed"><parent link="link3"/>'
                                  '<child link="deco"/></joint>'), ["link 'deco'", "collision mesh", "gone.stl", "not there"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_urdf_cogsym_cannot_take_is_refused_by_name(tmp_path, case):
    kwargs, words = BAD[case]
    path = write(tmp_path, arm_urdf(**kwargs))
    with pytest.raises(ModelError) as err:
        check_urdf(path, end_effector="tool")
    for word in words:
        assert word in str(err.value), (case, str(err.value))


def test_a_frame_that_is_not_a_link_is_refused(tmp_path):
    path = write(tmp_path, arm_urdf())
    with pytest.raises(ModelError, match="no link 'gripper'.*its links are world, base, link1"):
        check_urdf(path, end_effector="gripper")
    with pytest.raises(ModelError, match="not below the base link 'link2'"):
        check_urdf(path, base="link2", end_effector="link1")


def test_a_bad_urdf_on_the_command_line_exits_nonzero_and_builds_nothing(tmp_path):
    path = write(tmp_path, arm_urdf(drop_inertial=2))
    build = tmp_path / "builds"
    res = subprocess.run([sys.executable, "-m", "cogsym.cli", "rows", "--urdf", str(path), "--end-effector", "tool",
                          "--build-dir", str(build)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    assert "link 'link2'" in res.stderr and "<inertial>" in res.stderr
    assert "Traceback" not in res.stderr
    assert not build.exists() or not any(build.iterdir())


def test_an_srdf_or_a_misspelt_model_is_named_for_what_it_is(tmp_path):
    srdf = write(tmp_path, '<robot name="toy"><group name="arm"><chain base_link="base" tip_link="tool"/></group>'
                           '<disable_collisions link1="link1" link2="link2" reason="Adjacent"/></robot>', "toy.srdf")
    with pytest.raises(ModelError, match="no <link>: an SRDF.*pass the robot's .urdf"):
        check_urdf(srdf)
    from cogsym.declare.registry import model_spec

    with pytest.raises(ModelError, match="did you mean 'panda'"):
        model_spec("Panda")


def test_the_sphere_cover_contains_the_convex_hull_of_its_points():
    rng = np.random.default_rng(3)
    for _ in range(20):
        pts = rng.normal(size=(40, 3)) * rng.uniform(0.01, 0.3, size=3)
        pts = pts @ np.linalg.qr(rng.normal(size=(3, 3)))[0]
        spheres = cover(pts)
        w = rng.dirichlet(np.ones(len(pts)) * 0.3, size=2000)  # points of the convex hull
        inside = w @ pts
        d = np.min([np.linalg.norm(inside - c, axis=1) - r for c, r in spheres], axis=0)
        assert np.all(d <= 1e-12), d.max()
        assert 1 <= len(spheres) <= 2


# layer 2: what is derived --------------------------------------------------------------------------
def test_the_derived_choices_of_a_small_arm(tmp_path):
    path = write(tmp_path, arm_urdf(extra='<link name="finger"><inertial><mass value="0.01"/>'
                                          '<inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/>'
                                          '</inertial></link><joint name="finger_joint" type="prismatic">'
                                          '<parent link="link3"/><child link="finger"/>'
                                          '<limit lower="0" upper="0.04" velocity="0.1" effort="10"/></joint>'))
    d = derive_arm({"urdf": str(path), "end_effector": "tool"})
    assert d.robot["joints"] == ["joint1", "joint2", "joint3"]  # the finger (prismatic, off the chain) is fixed
    lo, hi = np.array(d.arm.limits.lower), np.array(d.arm.limits.upper)
    home = np.array(d.robot["home"])
    assert np.all((home > lo) & (home < hi))
    assert d.arm.limits.effort == (40.0, 40.0, 40.0) and d.arm.limits.velocity == (2.0, 2.0, 2.0)
    frames = {s.frame for s in d.robot["spheres"]}
    assert {"link2", "link3", "tool"} <= frames and "base" not in frames  # every moving link, not the base,
    assert "link1" not in frames  # and not link1, whose box is centred on joint 1's axis: it never moves
    # each box's corners lie inside a sphere on its link
    corners = 0.5 * np.array([[sx * 0.06, sy * 0.06, sz * 0.3] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    for link in ("link2", "link3"):
        mine = [s for s in d.robot["spheres"] if s.frame == link]
        pts = corners + [0, 0, 0.15]
        assert all(min(np.linalg.norm(p - np.array(s.offset)) - s.radius_m for s in mine) <= 1e-9 for p in pts)
    p = d.params
    assert p["sim"]["dt_s"] == 0.001 and p["control"]["class_k_joint"][0] == 2 * p["control"]["class_k_obs"][0]
    assert "braking rate" in d.notes["control.class_k"]
    assert 0 < p["scenario"]["ref_radius_m"] <= 0.15 and len(p["safety"]["obstacles_m"][0]) == 3


#: an envelope search small enough for the test suite (tests/test_envelope.py's QUICK)
QUICK_ENVELOPE = {"samples": 4000, "refine_states": 100, "refine_rounds": 4, "hold_states": 40}


def test_weak_motors_get_gains_they_can_brake_with_and_a_default_bound_inside_their_envelope(tmp_path, build_dir):
    """With 4 N m motors the gains of sqrt(a_min / r) alone (20 and 40 at 1 kHz) ask more deceleration near a joint
    limit at speed than the motors have: the envelope is 0. The braking rate lowers them to gains the arm can brake
    with, and the envelope is above 0 and valid."""
    from cogsym import Params, load
    from cogsym.certify.envelope import default_tau_h_max, envelope_for, inside_envelope
    from cogsym.declare.registry import urdf_spec

    path = write(tmp_path, arm_urdf(limit='<limit lower="-2.5" upper="2.5" velocity="2.0" effort="4"/>'))
    d = derive_arm({"urdf": str(path), "end_effector": "tool"})
    k = d.params["control"]["class_k_obs"][0]
    k_b = float(d.notes["control.class_k"].rsplit("k_b = ", 1)[1].split()[0])
    assert 0 < 2 * k <= k_b < 40.0
    base = Params().override(envelope=QUICK_ENVELOPE)
    envelopes = {}
    for rule, gains in (("derived", {}), ("sqrt(a_min / r)", {"class_k_obs": [20.0, 20.0], "class_k_joint": [40.0, 40.0],
                                                               "class_k_v": 20.0})):
        spec = urdf_spec({"urdf": str(path), "end_effector": "tool", "params": {"control": gains}}, base)
        env, _ = envelope_for(load(spec, build_dir=build_dir), spec.params)
        envelopes[rule] = env
    assert envelopes["sqrt(a_min / r)"].tau_h_max_guaranteed == 0.0
    env = envelopes["derived"]
    assert env.valid and env.tau_h_max_guaranteed > 0.05
    # a run that gives no bound takes one inside the envelope (the fixed default of 1 N m is outside it)
    params = urdf_spec({"urdf": str(path), "end_effector": "tool"}, base).params
    assert params.safety.tau_h_max_rule == "envelope" and not inside_envelope(env, params, 1.0, "proposed")[0]
    tau = default_tau_h_max(env, params)
    assert 0.9 * env.tau_h_max_guaranteed <= tau <= env.tau_h_max_guaranteed
    assert inside_envelope(env, params, tau, "proposed")[0]


def test_a_value_the_caller_sets_is_not_derived(tmp_path):
    from cogsym import Params
    from cogsym.declare.registry import urdf_spec

    path = write(tmp_path, arm_urdf())
    table = {"urdf": str(path), "end_effector": "tool", "home": [0.1, 0.6, 1.2],
             "params": {"sim": {"dt_s": 0.002}, "control": {"class_k_v": 7.0}, "safety": {"hold_taylor_order": 3}}}
    spec = urdf_spec(table, Params().override(uncertainty={"masses_rel": 0.1}))
    assert spec.params.sim.dt_s == 0.002 and spec.params.control.class_k_v == 7.0
    assert spec.params.safety.hold_taylor_order == 3  # the global default, chosen: not derived away
    assert spec.params.uncertainty.masses_rel == 0.1
    assert spec.robot.home == (0.1, 0.6, 1.2)
    assert spec.params.control.class_k_obs != Params().control.class_k_obs  # still derived
    # the same declaration from its final parameters: derivation is a function of the table alone
    again = urdf_spec(table, spec.params)
    assert again.params == spec.params
    with pytest.raises(ModelError, match="params sets arm.masses_kg"):
        urdf_spec(dict(table, params={"arm": {"masses_kg": [1.0]}}))


def test_a_config_sets_what_would_be_derived(tmp_path):
    from cogsym.cli import main

    path = write(tmp_path, arm_urdf())
    config = tmp_path / "c.toml"
    config.write_text(f'[robot]\nurdf = "{path}"\nend_effector = "tool"\n[safety]\nhold_taylor_order = 3\n'
                      "[sim]\ndt_s = 0.004\n")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["params", "--config", str(config)]) == 0
    text = buf.getvalue()
    assert "hold_taylor_order = 3" in text and "dt_s = 0.004" in text


def test_describe_prints_toml_that_declares_the_same_model(tmp_path):
    import tomllib

    from cogsym.cli import main
    from cogsym.declare.registry import model_spec, urdf_model_name

    path = write(tmp_path, arm_urdf())
    out = subprocess.run([sys.executable, "-m", "cogsym.cli", "describe", "--urdf", str(path), "--end-effector", "tool"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    tables = tomllib.loads(out.stdout)
    assert tables["robot"]["joints"] == ["joint1", "joint2", "joint3"]
    config = tmp_path / "arm.toml"
    config.write_text(out.stdout)
    robot = dict(tables.pop("robot"))
    first = model_spec(urdf_model_name({"urdf": str(path), "end_effector": "tool"}))
    # every value describe printed, given back as the arm's own: the same model
    robot["params"] = {sec: v for sec, v in tables.items()}
    again = model_spec(urdf_model_name(robot))
    assert again.params == first.params
    assert [(b.name, b.sphere) for b in again.barriers] == [(b.name, b.sphere) for b in first.barriers]
    assert again.robot.home == first.robot.home
    assert "# given" in subprocess.run([sys.executable, "-m", "cogsym.cli", "describe", "--config", str(config)],
                                       capture_output=True, text=True, timeout=120).stdout.split("[sim]")[1]
    assert main(["describe", "--config", str(config)]) == 0


def test_the_registered_arms_take_the_same_path():
    from cogsym.declare.registry import panda, ur5

    assert panda().robot.joints == tuple(f"panda_joint{i}" for i in range(1, 8))  # the fingers (prismatic) fixed
    assert ur5().robot.joints == ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                                  "wrist_2_joint", "wrist_3_joint")
    for spec in (panda(), ur5()):
        assert spec.params.control.qp_metric == "inertia" and spec.params.mpc.hessian == "gauss-newton"
        assert spec.params.safety.sampled_data_margin is True and spec.params.safety.hold_taylor_order == 2
    assert panda().params.sim.dt_s == 0.001 and ur5().params.sim.dt_s == 0.002
    assert panda().params.control.class_k_v == 20.0 and ur5().params.control.class_k_v == 5.0


def test_the_ur5s_gains_are_the_callers():
    from cogsym import Params
    from cogsym.declare.registry import model_spec, ur5

    assert ur5(Params().override(control={"class_k_v": 9.0})).params.control.class_k_v == 9.0
    assert model_spec("ur5", overrides={"control": {"class_k_obs": [6.0, 12.0]}}).params.control.class_k_obs == (6.0, 12.0)


def test_a_users_own_panda_urdf_is_not_the_registered_panda(tmp_path):
    from cogsym import Params
    from cogsym.declare.registry import model_spec, redeclared_arm

    path = write(tmp_path, arm_urdf(), name="panda.urdf")
    spec = model_spec(str(path))
    assert spec.name == "panda"
    with pytest.raises(ParameterError, match="not a registered URDF arm"):
        redeclared_arm(spec, Params())


def test_joints_given_are_checked_and_a_partial_task_is_refused(tmp_path):
    from cogsym.declare.registry import urdf_spec

    path = write(tmp_path, arm_urdf())
    with pytest.raises(ModelError, match="no joint named 'joint9'"):
        derive_arm({"urdf": str(path), "end_effector": "tool", "joints": ["joint1", "joint9"]})
    with pytest.raises(ModelError, match="'tool_joint' is 'fixed'"):
        derive_arm({"urdf": str(path), "end_effector": "tool", "joints": ["tool_joint"]})
    with pytest.raises(ModelError, match="'joint3' is not between"):
        derive_arm({"urdf": str(path), "end_effector": "link2", "joints": ["joint1", "joint3"]})
    assert check_urdf(path, end_effector="tool", joints_given=["joint2", "joint3"])[3] == ["joint2", "joint3"]
    with pytest.raises(ModelError, match="scenario.ref_radius_m given, but not.*safety.obstacles_m"):
        urdf_spec({"urdf": str(path), "end_effector": "tool", "params": {"scenario": {"ref_radius_m": 0.1}}})


def test_degenerate_and_bad_collision_shapes(tmp_path):
    assert all(np.isfinite(r) for _, r in cover(np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]])))  # a segment
    assert cover(np.zeros((1, 3)))[0][1] == 0.0
    bad = arm_urdf().replace('<box size="0.06 0.06 0.3"/>', '<cylinder radius="wide" length="0.3"/>', 1)
    with pytest.raises(ModelError, match="link 'link1'.*radius='wide'"):
        derive_arm({"urdf": str(write(tmp_path, bad)), "end_effector": "tool"})


def test_a_floating_joint_off_the_arm_is_fixed_but_one_under_it_is_a_moving_base(tmp_path):
    extra = ('<link name="cup"><inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" '
             'izz="1e-4"/></inertial></link><joint name="cup_joint" type="floating"><parent link="world"/>'
             '<child link="cup"/></joint>')
    assert check_urdf(write(tmp_path, arm_urdf(extra=extra)), end_effector="tool")[3] == ["joint1", "joint2", "joint3"]


JAW = ('<link name="palm">' + INERTIAL.format(h=0.02, m=0.2) + '</link><joint name="palm_joint" type="fixed">'
       '<origin xyz="0 0 0.3"/><parent link="link3"/><child link="palm"/></joint>'
       '<link name="{jaw}">' + INERTIAL.format(h=0.02, m=0.02) + '</link><joint name="{drive}" type="revolute">'
       '<parent link="palm"/><child link="{jaw}"/><axis xyz="1 0 0"/>'
       '<limit lower="0" upper="1" velocity="2" effort="5"/></joint>{more}')
MIMIC = ('<link name="jaw2">' + INERTIAL.format(h=0.02, m=0.02) + '</link><joint name="{drive}_2" type="revolute">'
         '<parent link="palm"/><child link="jaw2"/><axis xyz="1 0 0"/><mimic joint="{drive}"/>'
         '<limit lower="0" upper="1" velocity="2" effort="5"/></joint>')


@pytest.mark.parametrize("jaw, drive, more, why", [
    ("moving_jaw", "j4", "", "a jaw"),                                     # named by its link
    ("link4", "gripper", "", "'gripper'"),                                 # named by its joint
    ("link4", "j4", MIMIC.format(drive="j4"), "mimics it"),                # a drive another joint mimics
])
def test_the_default_end_effector_is_the_tool_frame_not_a_finger(tmp_path, jaw, drive, more, why):
    """A revolute jaw below the palm is one joint deeper than the tool frame; the chain stops at the palm,
    the jaw's joints are fixed, and describe says which and why."""
    path = write(tmp_path, arm_urdf(extra=JAW.format(jaw=jaw, drive=drive, more=more)).replace(
        '<link name="tool"/>', "").replace('<joint name="tool_joint" type="fixed"><origin xyz="0 0 0.3"/><parent '
                                           'link="link3"/><child link="tool"/></joint>', ""))
    _, _, ee, joints = check_urdf(path)
    assert (ee, joints) == ("palm", ["joint1", "joint2", "joint3"])
    d = derive_arm({"urdf": str(path)})
    assert d.robot["end_effector"] == "palm" and drive in d.notes["gripper"] and why in d.notes["gripper"]
    assert check_urdf(path, end_effector=jaw)[3] == ["joint1", "joint2", "joint3", drive]  # the override stays


@pytest.mark.parametrize("rel, tool, fixed", [
    ("so_arm_description/urdf/so101.urdf", "gripper_frame_link", "gripper"),
    ("talos_data/robots/talos_left_arm.urdf", "gripper_left_base_link", "gripper_left_joint"),
])
def test_the_tool_frame_of_two_arms_with_grippers(rel, tool, fixed):
    from cogsym.declare.urdf import example_robot_urdf

    try:
        path = example_robot_urdf(rel)
    except ModelError as e:
        pytest.skip(str(e))
    _, _, ee, joints = check_urdf(path, meshes=False)
    assert ee == tool and fixed not in joints


def test_a_derived_task_is_one_the_runs_reference_follows_for_the_whole_run():
    """The UR3's first candidate circle passes 64 points of inverse kinematics, but the run's reference (minimum-norm
    continuation from home) straightens the elbow and meets the singularity after 3 s. The derivation checks the
    reference itself, so the derived task is one it follows for the run's 30 s."""
    import casadi as cs

    from cogsym import Params
    from cogsym.declare.robots import follow_path
    from cogsym.declare.urdf import example_robot_urdf
    from cogsym.sim.references import circle_path

    try:
        path = example_robot_urdf("ur_description/urdf/ur3_robot.urdf")
    except ModelError as e:
        pytest.skip(str(e))
    d = derive_arm({"urdf": str(path)})
    params = Params.from_dict(d.params)
    t = np.arange(0.0, params.sim.T_total_s, 0.01)  # 100 Hz: the elbow's singularity is met at 1 kHz and here alike
    q = cs.SX.sym("q", d.arm.n)
    p = d.arm.end_effector(q)
    pj_f = cs.Function("pj", [q], [p, cs.jacobian(p, q)])

    def pj(qv):
        pv, J = pj_f(qv)
        return np.asarray(pv, float).ravel(), np.asarray(J, float)

    Q, failed = follow_path(pj, d.robot["home"], circle_path(params, t)[0])
    assert failed is None and np.all(np.isfinite(Q))
    lo, hi = np.array(d.arm.limits.lower), np.array(d.arm.limits.upper)
    assert np.all((Q >= lo) & (Q <= hi))
    first = params.override(scenario={"ref_center_m": [0.3903, 0.2178, 0.1837], "ref_radius_m": 0.141,
                                      "ref_phase_rad": -1.38282})  # the candidate 64 points of IK accepted
    assert follow_path(pj, d.robot["home"], circle_path(first, t)[0])[1] is not None


# layer 3: arms no other test names, against Pinocchio -------------------------------------------------
THREE = {"xarm7": ("xarm_description/urdf/xarm7.urdf", "link_eef"),
         "z1": ("z1_description/urdf/z1.urdf", "gripperStator"),
         "kinova": ("kinova_description/robots/kinova.urdf", "j2s6s200_end_effector")}


@pytest.mark.parametrize("arm", list(THREE))
def test_an_arm_from_its_urdf_alone_has_pinocchios_mass_matrix_and_gravity(arm):
    pin = pytest.importorskip("pinocchio", reason="pin is not installed (pip install 'cogsym[test]')")
    import casadi as cs

    from cogsym.declare.registry import model_spec, urdf_model_name
    from cogsym.declare.urdf import example_robot_urdf

    rel, ee = THREE[arm]
    path = example_robot_urdf(rel)
    spec = model_spec(urdf_model_name({"urdf": str(path), "end_effector": ee}))
    robot = spec.robot
    full = pin.buildModelFromXML(robot.urdf_text)  # cogsym's prepared text: the same joints fixed
    full.gravity.linear = np.array([0.0, 0.0, -robot.g0])
    data = full.createData()
    q = cs.SX.sym("q", robot.n)
    f = cs.Function("f", [q], [robot.mass_matrix(q), robot.gravity(q)])
    joints = [full.joints[full.getJointId(j)] for j in robot.joints]
    idx = [j.idx_v for j in joints]
    rng = np.random.default_rng(0)
    lo = np.maximum(np.array(robot.limits.lower), -np.pi)
    hi = np.minimum(np.array(robot.limits.upper), np.pi)
    for _ in range(5):
        qv = rng.uniform(lo, hi)
        qp = pin.neutral(full)
        for j, v in zip(joints, qv):  # a continuous joint is (cos, sin) in Pinocchio
            qp[j.idx_q : j.idx_q + j.nq] = [np.cos(v), np.sin(v)] if j.nq == 2 else [v]
        M_ref = pin.crba(full, data, qp)
        M_ref = np.triu(M_ref) + np.triu(M_ref, 1).T
        G_ref = pin.computeGeneralizedGravity(full, data, qp)
        M, G = (np.asarray(v, float) for v in f(qv))
        np.testing.assert_allclose(M, M_ref[np.ix_(idx, idx)], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(G.ravel(), G_ref[idx], rtol=1e-9, atol=1e-9)
    assert json.loads(json.dumps(robot.describe()))["n"] == robot.n


def test_editing_the_urdf_names_a_new_build(tmp_path):
    from cogsym.compile.builds import generate_for
    from cogsym.declare.registry import model_spec, urdf_model_name
    from cogsym.symbolic.model import build_model

    path = write(tmp_path, arm_urdf())
    name = urdf_model_name({"urdf": str(path), "end_effector": "tool"})
    first = generate_for(build_model(model_spec(name)))
    assert generate_for(build_model(model_spec(name))).hash == first.hash  # the same file, the same build
    path.write_text(arm_urdf().replace('<mass value="0.5"/>', '<mass value="0.6"/>'))
    assert generate_for(build_model(model_spec(name))).hash != first.hash


def test_the_status_line_names_every_hard_barrier_below_zero():
    from cogsym.sim.trajectory import Trajectory
    from cogsym.study.metrics import hard_barrier_line

    N = 5
    h = np.ones((N, 3))
    sub = np.ones((N, 3))
    sub[2, 1] = -0.25  # the speed row, between two samples only; the obstacle holds
    meta = {"barriers": ["obs0", "v", "A"], "hard": [True, True, False]}
    tr = Trajectory({"h": h, "h_substep_min": sub}, meta)
    line = hard_barrier_line(tr)
    assert line.startswith("verdict: HARD BARRIER VIOLATED") and "v (min -0.25, below zero in 1 of 5 holds)" in line
    assert line.endswith("; held: obs0")
    sub[2, 1] = 1.0
    h[0, 2] = -1.0  # a soft row below zero is not a hard violation
    assert hard_barrier_line(tr).startswith("verdict: every hard barrier held (2 of them")
