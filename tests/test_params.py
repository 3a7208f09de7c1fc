"""The parameter object: Table 1 defaults, validation that names the field, TOML loading."""

import math

import pytest

from cogsym.declare.params import Params
from cogsym.errors import ParameterError


def test_defaults_are_table_1():
    p = Params()
    assert p.arm.masses_kg == (1.0, 0.5) and p.arm.lengths_m == (1.0, 0.7) and p.arm.gravity_m_s2 == 9.81
    assert p.safety.obstacles_m == ((1.2, 0.3),) and p.safety.d_safe_m == 0.3 and p.safety.v_max_rad_s == 4.0
    assert p.safety.A_min == 0.4 and p.safety.tau_h_max_Nm == 1.0
    c = p.cognitive
    assert (c.lambda0, c.mu, c.gamma, c.beta1, c.beta2, c.beta3) == (0.1, 0.05, 0.15, 0.2, 0.3, 0.5)
    assert (c.T_base, c.A_d, c.T_d) == (0.3, 0.85, 0.8)
    a = p.authority
    assert (a.A0, a.T0, a.k_A, a.k_T, a.k_a, a.k_t, a.k_alpha, a.eps, a.P1, a.P2) == (
        0.6, 0.5, 10.0, 10.0, 1.0, 2.0, 3.0, 0.15, 0.7, 0.5)
    r = p.regulator
    assert (r.k1, r.k2, r.k3, r.k4) == (1.1, 1.0, 1.0, 0.2)
    assert p.sim.dt_s == 0.01 and p.sim.T_total_s == 30.0


def test_frozen():
    p = Params()
    with pytest.raises(AttributeError):
        p.arm.masses_kg = (2.0, 1.0)


@pytest.mark.parametrize(
    "section, key, value, words",
    [
        ("safety", "A_min", 0.0, "(0, 1)"),
        ("safety", "A_min", 1.2, "(0, 1)"),
        ("authority", "eps", 0.5, "(0, 0.5)"),
        ("authority", "eps", -0.1, "(0, 0.5)"),
        ("authority", "P2", 0.8, "P1"),
        ("authority", "P2", 0.7, "P1"),
        ("arm", "masses_kg", [1.0, 0.0], "masses > 0"),
        ("arm", "masses_kg", [1.0, -0.5], "masses > 0"),
        ("arm", "lengths_m", [1.0, 0.0], "lengths > 0"),
        ("arm", "lengths_m", [1.0], "one length per mass"),
        ("safety", "d_safe_m", 0.0, "> 0"),
        ("safety", "v_max_rad_s", -4.0, "(0, 1000]"),
        ("safety", "obstacles_m", [[1.0]], "[x, y]"),
        ("cognitive", "T_base", 1.5, "[0, 1]"),
        ("cognitive", "lambda0", 0.0, "> 0"),
        ("control", "rho_v", 1e7, "rho_obs > rho_v > rho_A"),
        ("control", "slack_penalty", "cubic", "'quadratic', 'linear'"),
        ("control", "class_k_obs", [1.0], "two gains"),
        ("sim", "dt_s", 0.0, "(0, 1]"),
        ("arm", "gravity_m_s2", "9.81", "expected a number"),
        ("safety", "A_min", float("nan"), "expected a number"),
        ("authority", "adaptive_thresholds", 1, "true or false"),
        ("safety", "correction_authority", "half", "'scaled', 'full'"),
    ],
)
def test_bad_values_name_field_value_and_rule(section, key, value, words):
    with pytest.raises(ParameterError) as err:
        Params.from_dict({section: {key: value}})
    msg = str(err.value)
    assert f"{section}.{key}" in msg and words in msg
    assert repr(_as_shown(value)) in msg  # the offending value is shown


def _as_shown(v):
    """Lists are reported as lists (as a TOML file writes them), their numbers as floats."""
    def inner(e):
        return [inner(x) for x in e] if isinstance(e, list) else float(e) if type(e) is int else e

    return inner(v) if isinstance(v, list) else v


def test_bad_value_is_also_a_value_error():
    with pytest.raises(ValueError):
        Params.from_dict({"safety": {"A_min": 2.0}})


def test_misspelt_key_lists_valid_keys():
    with pytest.raises(ParameterError) as err:
        Params.from_dict({"safety": {"A_mn": 0.5}})
    msg = str(err.value)
    assert "safety.A_mn" in msg and "A_min" in msg and "d_safe_m" in msg


def test_unknown_section_lists_valid_sections():
    with pytest.raises(ParameterError) as err:
        Params.from_dict({"saftey": {"A_min": 0.5}})
    assert "saftey" in str(err.value) and "safety" in str(err.value)


def test_toml_round_trip(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('[arm]\nmasses_kg = [1.2, 0.6]\nmass_model = "rod"\n[safety]\nA_min = 0.45\nobstacles_m = [[1.0, 0.2], [0.0, 1.5]]\n'
                 '[control]\ntau_r_max_Nm = inf\n')
    p = Params.from_toml(f)
    assert p.arm.masses_kg == (1.2, 0.6) and p.arm.mass_model == "rod"
    assert p.safety.A_min == 0.45 and p.safety.obstacles_m == ((1.0, 0.2), (0.0, 1.5))
    assert math.isinf(p.control.tau_r_max_Nm)
    assert p.cognitive == Params().cognitive  # untouched sections keep their defaults
    assert Params.from_dict(p.to_dict()) == p


def test_toml_errors_name_the_file(tmp_path):
    with pytest.raises(ParameterError, match="does not exist"):
        Params.from_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[arm\nmasses_kg = 1")
    with pytest.raises(ParameterError, match="not valid TOML"):
        Params.from_toml(bad)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("[arm]\nmasses = [1.0, 0.5]\n")
    with pytest.raises(ParameterError, match="valid keys of \\[arm\\]"):
        Params.from_toml(wrong)


def test_override_validates():
    p = Params().override(arm={"masses_kg": (2.0, 0.5)})
    assert p.arm.masses_kg == (2.0, 0.5)
    with pytest.raises(ParameterError):
        Params().override(arm={"masses_kg": (2.0, -0.5)})


@pytest.mark.parametrize("section,key,value,words", [
    ("control", "Kp", float("inf"), "finite"),
    ("sim", "dt_s", 0.3, "unstable"),
    ("sim", "T_total_s", 0.005, "at least one sample"),
    ("safety", "v_max_rad_s", 1e300, "rad/s"),
    ("safety", "tau_h_max_Nm", 1e308, "N m"),
])
def test_insane_values_are_rejected_naming_the_field(section, key, value, words):
    with pytest.raises(ParameterError) as err:
        Params.from_dict({section: {key: value}})
    assert f"{section}.{key}" in str(err.value) and words in str(err.value)


def test_settings_hold_exactly_the_run_time_half_and_go_back_validated():
    from cogsym.declare.params import RUNTIME_ONLY, Settings, SimParams

    p = Params().override(sim={"T_total_s": 2.0}, safety={"tau_h_max_Nm": 0.4, "A_min": 0.5})
    got = p.settings.to_dict()
    assert set(got) == set(RUNTIME_ONLY)
    for sec, fields in RUNTIME_ONLY.items():
        assert set(got[sec]) == (set(getattr(p, sec).to_dict()) if fields is None else set(fields)), sec
    back = Params().with_settings(p.settings)
    assert (back.sim.T_total_s, back.safety.tau_h_max_Nm, back.safety.A_min) == (2.0, 0.4, Params().safety.A_min)
    with pytest.raises(ParameterError, match="safety.tau_h_max_Nm"):
        Settings(tau_h_max_Nm=-1.0)
    with pytest.raises(ParameterError, match="sim.dt_s = 0.3"):  # the gains' stability check comes back with it
        Params().with_settings(Settings(sim=SimParams(dt_s=0.3)))
