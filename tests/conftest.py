"""Shared fixtures: seeded random states, one compiled build per model per session."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from cogsym.compile.runtime import load
from cogsym.declare.registry import MODELS
from cogsym.symbolic.model import build_model

N_STATES = 200  # the issue asks for no fewer than 200 seeded random states per model


def random_inputs(rng: np.random.Generator, model, eps: float = 0.15) -> dict[str, np.ndarray | float]:
    """One random value for every runtime input a model Function can take."""
    n = model.system.n
    x = np.concatenate(
        [rng.uniform(-np.pi, np.pi, n), rng.uniform(-3.0, 3.0, n), rng.uniform(0.0, 1.0, 2)]
    )
    return {
        "x": x,
        "u": rng.uniform(-20.0, 20.0, n + 1),
        "tau_h": rng.uniform(-1.0, 1.0, n),
        "alpha": rng.uniform(eps, 1.0 - eps),
        "c_task": rng.uniform(0.0, 1.0),
        "f_int": rng.uniform(0.0, 1.0),
        "tau_h_max": rng.uniform(0.0, 2.0),
        "q_d": rng.uniform(-np.pi, np.pi, n),
        "qd_d": rng.uniform(-2.0, 2.0, n),
        "qdd_d": rng.uniform(-5.0, 5.0, n),
        # inputs of the authority and regulator Functions
        "A": rng.uniform(0.0, 1.0),
        "T": rng.uniform(0.0, 1.0),
        "dt": rng.uniform(0.001, 0.1),
        "disturbed": float(rng.integers(0, 2)),
        # the plant's link masses relative to the model's
        "mass_scale": rng.uniform(0.7, 1.3, n),
    }


def require_distribution(name: str, extra: str) -> None:
    """Skip the calling module unless the distribution ``name`` is installed (a data package with no
    importable module, such as example-robot-data, which importorskip cannot test)."""
    from importlib.metadata import PackageNotFoundError, distribution

    try:
        distribution(name)
    except PackageNotFoundError:
        pytest.skip(f"{name} is not installed (pip install 'cogsym[{extra}]')", allow_module_level=True)


def pick(inputs: dict, fn) -> dict:
    """The entries of ``inputs`` that ``fn`` (a casadi.Function or a cogsym NumericFunction) takes."""
    names = fn.name_in() if hasattr(fn, "name_in") else [name for name, _, _ in fn.layout.inputs]
    return {name: inputs[name] for name in names}


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def build_dir(tmp_path_factory):
    """One build directory for the whole run, shared by pytest-xdist's workers (builds are
    locked and verified, so concurrent users compile each model once)."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    path = root / "generated"
    path.mkdir(exist_ok=True)
    return path


#: the models every generic test runs on: the planar arms. The real arms (panda, ur5) have tests
#: of their own (test_urdf.py against Pinocchio, test_mujoco_plant.py, test_arms.py): a build of each
#: takes ~25 s, and their barriers are another set (sphere obstacles, joint limits)
GENERIC_MODELS = ("paper_2link", "planar_3link")


@pytest.fixture(scope="session", params=GENERIC_MODELS)
def model_name(request) -> str:
    return request.param


@pytest.fixture(scope="session")
def model(model_name):
    return build_model(MODELS[model_name]())


@pytest.fixture(scope="session")
def compiled(model, build_dir):
    return load(model, backend="c", build_dir=build_dir)


@pytest.fixture(scope="session")
def interpreted(model):
    return load(model, backend="casadi")


@pytest.fixture(scope="session")
def paper_model():
    return build_model(MODELS["paper_2link"]())


@pytest.fixture
def sigint_raises():
    """This process turns SIGINT into KeyboardInterrupt, whatever it inherited (a shell starts background
    jobs with SIGINT ignored, which Python then keeps)."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)
