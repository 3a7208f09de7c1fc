"""The exact-hold rows of the real arms and of an arm from its URDF alone, against dense integration of the
hold (as tests/test_hold_rows.py does for the planar arms; a module of its own so that it runs beside it)."""

from __future__ import annotations

import pytest

from cogsym.certify.envelope import CERT_TOL
from cogsym.declare.registry import urdf_spec

from test_hold_rows import check_dense, dense
from test_urdf_derive import arm_urdf, write

#: (model, states, masses_rel of the box checked, tau_h_max): the real arms with their exact model at 1 N m
#: (their declared box is none); few states, each integrated for every hard row (ten of them) and program
DENSE = {"panda": (30, 0.0, 1.0), "ur5": (40, 0.0, 1.0)}


@pytest.mark.parametrize("name", sorted(DENSE))
def test_dense_holds_never_take_a_hard_barrier_below_zero(name, build_dir):
    check_dense(name, *DENSE[name], build_dir)


def test_dense_holds_of_an_arm_from_its_urdf(tmp_path, build_dir):
    spec = urdf_spec({"urdf": str(write(tmp_path, arm_urdf())), "end_effector": "tool"})
    met, cert = dense(spec, spec.params, 150, 1.0, build_dir)
    print(f"urdf arm: met {met.mean():.3f}; {cert.checks} holds, psi_min {cert.psi_min:.3g}")
    assert met.mean() > 0.9 and cert.psi_min >= -CERT_TOL
