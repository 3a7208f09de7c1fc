"""A campaign as a declaration: the TOML file, validated, and the runs it stands for.

A campaign file has one ``[campaign]`` table of lists whose product gives the runs::

    [campaign]
    models    = ["paper_2link"]            # registered names, path/file.py:function or path/arm.urdf
    scenarios = ["disturbance", "fault"]
    methods   = ["proposed", "fixed-weight"]
    tau_h_max = [0.2, 1.0, 5.0]            # N m
    humans    = ["sine", "worst-case"]     # cogsym.sim.humans
    seeds     = 20                         # a count (0 .. 19) or a list
    samples   = 500                        # optional: a seeded random sample of the product
    seed      = 0                          # the seed of that sample and of the plants

    [campaign.plant]                       # how the simulated arm differs from the model
    masses_rel = 0.3                       # each link mass x U(1 - r, 1 + r), per run
    engine = "model"                       # or "mujoco": MuJoCo integrates the arm (URDF models)
    masses     = "uniform"                 # or "corners": each factor 1 - r or 1 + r

    [campaign.params]                      # parameter overrides to sweep ("section.field")
    "safety.sampled_data_margin" = [true, false]
    "control.Kp" = [50.0, 100.0]

The product is taken in the order model x parameter point x scenario x method x human x
tau_h_max x seed; a run's ``run`` number is its position in it (with ``samples``, the
position in the whole product, so a sample's runs keep their numbers). The plant a run
gets is drawn from the campaign's ``seed`` and the run's model, scenario, method, human,
bound and seed, not from its parameter point: every point of a sweep meets the same
plants, so points are compared on the same arms.

Everything is validated before any run, by the mechanism that validates parameters: the
``[campaign]`` and ``[campaign.plant]`` tables are :class:`~cogsym.declare.params.Section`
dataclasses (:class:`CampaignTable`, :class:`PlantTable`) whose fields carry their rules, so
unknown keys, empty lists and values outside their ranges are refused naming the key; then
repeated values, and every parameter point through the model's own factory (as ``--config`` is). :func:`load_campaign` raises :class:`~cogsym.errors.ParameterError`
naming the key and the fix.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cogsym.declare.params import TAU_H_LIMIT, Params, Section, check_tau_h_max, nonempty_all, param, read_toml
from cogsym.declare.registry import model_spec
from cogsym.declare.urdf import UrdfArm
from cogsym.errors import CogsymError, ParameterError
from cogsym.sim.humans import HUMANS
from cogsym.sim.scenarios import SCENARIOS
from cogsym.sim.simulate import PLANTS, SIM_METHODS

#: how a plant's link-mass factors are drawn from [1 - r, 1 + r]
MASSES_SAMPLING = ("uniform", "corners")
#: int64's largest value: the store's integer columns (a run number, a seed) must fit
INT64_MAX = 2**63 - 1
#: campaigns of more runs are refused unless ``--yes`` or ``campaign.max_runs`` allows them: listing
#: 10^6 runs takes tens of seconds and about a GB before the first run
MAX_RUNS = 100_000
#: the order of the product (and of :attr:`Campaign.axes`)
AXES = ("model", "point", "scenario", "method", "human", "tau_h_max", "seed")


def _one_of(choices: tuple[str, ...]):
    """``why_not`` of a list of choices: the entry that is none of them."""
    return lambda v: None if v in choices else f"expected one of {', '.join(choices)}"


def _seeds_ok(v) -> bool:
    """A count in [1, 2^63 - 1], or a non-empty list of seeds in [0, 2^63 - 1] (the store's int64;
    the kind count_or_ints made them ints)."""
    return nonempty_all(lambda s: 0 <= s <= INT64_MAX)(v) if isinstance(v, tuple) else 1 <= v <= INT64_MAX


@dataclass(frozen=True, kw_only=True)
class CampaignTable(Section):
    """The ``[campaign]`` table, each key checked as parameters are (cogsym.declare.params);
    ``plant`` and ``params`` are its sub-tables (:class:`PlantTable`, the sweep)."""

    _section = "campaign"
    _what = "key"
    models: tuple = param(("paper_2link",), nonempty_all(lambda m: True),
                          "a non-empty list of registered names or path/file.py:function", kind="strs")
    scenarios: tuple = param(SCENARIOS, nonempty_all(lambda v: v in SCENARIOS),
                             "a non-empty list of " + ", ".join(SCENARIOS), kind="strs", why_not=_one_of(SCENARIOS))
    methods: tuple = param(("proposed",), nonempty_all(lambda v: v in SIM_METHODS),
                           "a non-empty list of " + ", ".join(SIM_METHODS), kind="strs", why_not=_one_of(SIM_METHODS))
    humans: tuple = param(("sine",), nonempty_all(lambda v: v in HUMANS),
                          "a non-empty list of " + ", ".join(HUMANS), kind="strs", why_not=_one_of(HUMANS))
    #: None: the base parameters' safety.tau_h_max_Nm
    tau_h_max: tuple | None = param(None, lambda vs: vs is None or nonempty_all(lambda v: check_tau_h_max(v) is None)(vs),
                                    f"a non-empty list of bounds in [0, {TAU_H_LIMIT:g}] N m", kind="vec?",
                                    why_not=check_tau_h_max)
    seeds: Any = param(1, _seeds_ok, f"a count in [1, 2^63 - 1] (seeds 0 .. count - 1) or a non-empty list of integers "
                       f"in [0, 2^63 - 1 = {INT64_MAX}] (the range of the store's seed column)", kind="count_or_ints",
                       why_not=lambda s: None if 0 <= s <= INT64_MAX else
                       f"outside [0, 2^63 - 1 = {INT64_MAX}], the range of the store's seed column")
    samples: int | None = param(None, lambda v: v is None or v >= 1, "an integer >= 1 (the size of a seeded "
                                "sample of the product)", kind="int?")
    seed: int = param(0, lambda v: 0 <= v <= INT64_MAX, f"an integer in [0, {INT64_MAX}]", kind="int")
    max_runs: int = param(MAX_RUNS, lambda v: v >= 1, "an integer >= 1 (a campaign of more runs is refused "
                          "unless --yes is given)", kind="int")
    batch_size: int | None = param(None, lambda v: v is None or v >= 1, "an integer >= 1", kind="int?")
    plant: Any = param({}, None, "a table ([campaign.plant])", kind="table")
    params: Any = param({}, None, "a table ([campaign.params]) of \"section.field\" = [values]", kind="table")


@dataclass(frozen=True, kw_only=True)
class PlantTable(Section):
    """``[campaign.plant]``: how each run's simulated arm differs from the model."""

    _section = "campaign.plant"
    _what = "key"
    masses_rel: float = param(0.0, lambda v: 0.0 <= v < 1.0, "a number in [0, 1) (each link mass is drawn from "
                              "[1 - r, 1 + r] times the model's)")
    masses: str = param("uniform", lambda v: v in MASSES_SAMPLING, "one of " + ", ".join(MASSES_SAMPLING), kind="str")
    engine: str = param("model", lambda v: v in PLANTS, "one of " + ", ".join(PLANTS) + " (\"mujoco\": MuJoCo "
                        "integrates the arm, for models from a URDF)", kind="str")


@dataclass(frozen=True)
class Point:
    """One point of the ``[campaign.params]`` sweep: ``(("section.field", value), ...)``."""

    items: tuple[tuple[str, Any], ...]

    def label(self) -> str:
        """``section.field=value, ...`` ("defaults" for the empty point)."""
        return ", ".join(f"{k}={_show(v)}" for k, v in self.items) or "defaults"

    def nested(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for key, value in self.items:
            sec, field = key.split(".", 1)
            out.setdefault(sec, {})[field] = value
        return out


@dataclass(frozen=True)
class Build:
    """What the campaign knows of one (model, point) before anything is built: its
    parameter overrides (base config merged with the point), its barriers, its links."""

    model: str
    point: Point
    overrides: dict[str, dict[str, Any]]
    barriers: tuple[str, ...]
    hard: tuple[bool, ...]
    n: int

    @property
    def key(self) -> str:
        """Runs with the same key load the same build (one model, one set of parameters)."""
        return build_key(self.model, canonical(self.overrides))


@dataclass(frozen=True, kw_only=True)
class Campaign:
    """A validated campaign (see the module docstring); :meth:`runs` lists its runs."""

    name: str
    source: Path
    models: tuple[str, ...]
    points: tuple[Point, ...]
    scenarios: tuple[str, ...]
    methods: tuple[str, ...]
    humans: tuple[str, ...]
    tau_h_max: tuple[float, ...]
    seeds: tuple[int, ...] | range  # a count of seeds stays a range: 10^12 of them list nothing
    samples: int | None
    seed: int
    batch_size: int | None
    max_runs: int
    masses_rel: float
    masses: str
    engine: str  # the plant that integrates the arm: "model" or "mujoco" (RunSpec.plant)
    base: dict[str, dict[str, Any]]  # the --config overrides
    builds: tuple[Build, ...]  # one per (model, point), in the product's order

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self.models), len(self.points), len(self.scenarios), len(self.methods), len(self.humans),
                len(self.tau_h_max), len(self.seeds))

    @property
    def product_size(self) -> int:
        return math.prod(self.shape)

    @property
    def barriers(self) -> tuple[str, ...]:
        """Every barrier of every model of the campaign (the per-barrier columns)."""
        return tuple(dict.fromkeys(b for build in self.builds for b in build.barriers))

    def indices(self) -> np.ndarray:
        """The run numbers: the whole product, or the seeded sample of ``samples`` of it (sorted)."""
        P = self.product_size
        if self.samples is None:
            return np.arange(P)
        rng = np.random.default_rng(self.seed)
        return np.sort(rng.choice(P, size=self.samples, replace=False))

    def runs(self, limit: int | None = None) -> list[dict[str, Any]]:
        """One spec per run (the spec columns of ``runs.parquet``), in run order (``limit``: the first
        ``limit`` runs of the product only, without drawing the sample)."""
        out = []
        runs = self.indices() if limit is None else range(min(limit, self.product_size))
        for run in runs:
            i_model, i_point, i_scen, i_method, i_human, i_tau, i_seed = np.unravel_index(int(run), self.shape)
            build = self.builds[i_model * len(self.points) + i_point]
            spec = {
                "run": int(run),
                "model": build.model,
                "point": build.point.label(),
                "scenario": self.scenarios[i_scen],
                "method": self.methods[i_method],
                "human": self.humans[i_human],
                "tau_h_max": float(self.tau_h_max[i_tau]),
                "seed": int(self.seeds[i_seed]),
            }
            spec["mass_scale"] = self.plant_of(spec, build.n)
            spec["plant"] = self.engine
            spec["params"] = canonical(build.overrides)
            spec["run_id"] = run_id(spec)
            out.append(spec)
        return out

    def plant_of(self, spec: Mapping[str, Any], n: int) -> list[float] | None:
        """The run's link-mass factors (None: the model's own arm); see the module docstring."""
        r = self.masses_rel
        if r == 0.0:
            return None
        key = "|".join(str(spec[k]) for k in ("model", "scenario", "method", "human", "tau_h_max", "seed"))
        rng = np.random.default_rng([self.seed, int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "little")])
        if self.masses == "corners":
            return [float(v) for v in np.where(rng.random(n) < 0.5, 1.0 - r, 1.0 + r)]
        return [float(v) for v in rng.uniform(1.0 - r, 1.0 + r, n)]

    @property
    def size(self) -> int:
        """The number of runs."""
        return self.product_size if self.samples is None else self.samples

    def hard_barriers(self) -> list[str]:
        """The barriers that are hard in the models that have them."""
        return [b for b in self.barriers if any(h for build in self.builds for n, h in zip(build.barriers, build.hard)
                                                if n == b)]

    def identity(self, specs: list[dict[str, Any]] | None = None) -> str:
        """A digest of every run's number and spec (``specs``: :meth:`runs`, if already listed):
        two campaigns with the same identity have the same runs."""
        return runs_identity(specs if specs is not None else self.runs())


def runs_identity(specs) -> str:
    """The digest of the runs ``specs`` (in run order): their numbers and spec digests."""
    h = hashlib.sha256()
    for spec in specs:
        h.update(f"{spec['run']}:{spec['run_id']};".encode())
    return h.hexdigest()[:16]


def build_key(model: str, params: str) -> str:
    """The :attr:`Build.key` of a run's ``model`` and ``params`` columns (the overrides' JSON)."""
    return model + "|" + params


def canonical(value: Any) -> str:
    """The JSON text of ``value`` with sorted keys (inf as Infinity, read back by json)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def run_id(spec: Mapping[str, Any]) -> str:
    """A run's identity: a digest of what it simulates (not of its number or outcomes)."""
    keys = ("model", "scenario", "method", "human", "tau_h_max", "seed", "mass_scale", "params")
    what = {k: spec[k] for k in keys}
    if spec.get("plant", "model") != "model":  # runs on the model's own plant keep their earlier identity
        what["plant"] = spec["plant"]
    return hashlib.sha256(canonical(what).encode()).hexdigest()[:20]


def _show(v: Any) -> str:
    """A value as a label shows it: short, and never the same for two different values."""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:g}" if float(f"{v:g}") == v else repr(v)
    return json.dumps(v) if isinstance(v, (list, tuple)) else str(v)


def _flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"control": {"Kp": [..]}}`` (an unquoted dotted key in TOML) -> ``{"control.Kp": [..]}``."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out |= _flatten(v, key + ".")
        else:
            out[key] = v
    return out


def _plain(v: Any) -> Any:
    """A parameter's value as TOML and JSON write it (tuples as lists)."""
    return [_plain(x) for x in v] if isinstance(v, (list, tuple)) else v


def _distinct(values: list, where: str) -> list:
    """``values``, unless two of them are equal once read (1 and 1.0): each run would be simulated twice."""
    seen = set()
    for v in values:
        key = canonical(_plain(v))
        if key in seen:
            raise ParameterError(f"{where} lists {v!r} twice (as read: {key}): each run would be simulated twice")
        seen.add(key)
    return values


def _list(table: Mapping[str, Any], key: str, default: list, where: str) -> list:
    value = table.get(key, default)
    if not isinstance(value, list):
        raise ParameterError(f"{where}.{key} = {value!r}: expected a list (write [{value!r}] for one value)")
    if not value:
        raise ParameterError(f"{where}.{key} is empty, so the campaign has no runs: give at least one value")
    return value


def load_campaign(path: str | Path, base: Mapping[str, Any] | None = None) -> Campaign:
    """Read and validate the campaign file ``path`` on the base overrides ``base`` (the
    ``--config`` file's tables); see the module docstring."""
    path = Path(path)
    data = read_toml(path)
    return campaign_from_dict(data, base or {}, name=path.stem, source=path)


def campaign_from_dict(data: Mapping[str, Any], base: Mapping[str, Any], *, name: str = "campaign",
                       source: Path = Path("<dict>")) -> Campaign:
    """:func:`load_campaign` for a parsed file (``data``: its tables)."""
    extra = sorted(set(data) - {"campaign"})
    if extra:
        raise ParameterError(f"{source}: unknown table [{extra[0]}]: a campaign file has one [campaign] table (with "
                             "[campaign.plant] and [campaign.params]); base parameters go in --config FILE.toml")
    c = data.get("campaign")
    if not isinstance(c, Mapping):
        raise ParameterError(f"{source}: no [campaign] table: declare the runs as in examples/campaigns/safety.toml")
    defaults = Params.from_dict(base)  # the base config must itself be valid
    t = CampaignTable.from_table(c)
    plant = PlantTable.from_table(t.plant)
    models = tuple(_distinct([_model_name(m) for m in t.models], "campaign.models"))
    scenarios = tuple(_distinct(list(t.scenarios), "campaign.scenarios"))
    methods = tuple(_distinct(list(t.methods), "campaign.methods"))
    humans = tuple(_distinct(list(t.humans), "campaign.humans"))
    taus = (defaults.safety.tau_h_max_Nm,) if t.tau_h_max is None else tuple(_distinct(list(t.tau_h_max),
                                                                                      "campaign.tau_h_max"))
    seeds = tuple(_distinct(list(t.seeds), "campaign.seeds")) if isinstance(t.seeds, tuple) else range(t.seeds)
    samples, seed, batch_size, max_runs = t.samples, t.seed, t.batch_size, t.max_runs
    masses_rel, masses, engine = plant.masses_rel, plant.masses, plant.engine

    sweep = _flatten(t.params)
    axes = []
    for key in sweep:
        if key.count(".") != 1:
            raise ParameterError(f"campaign.params: {key!r} is not \"section.field\" (for example \"control.Kp\")")
        values = _list(sweep, key, [], "campaign.params")
        sec, field = key.split(".")
        if key == "safety.tau_h_max_Nm":
            raise ParameterError("campaign.params.\"safety.tau_h_max_Nm\": every run's bound is its campaign.tau_h_max; "
                                 "list the bounds there")
        coerced = []
        for v in values:  # each value alone, so the error names it; as the parameters hold it (100 -> 100.0)
            try:
                coerced.append(getattr(getattr(defaults.override(**{sec: {field: v}}), sec), field))
            except ParameterError as exc:
                raise ParameterError(f"campaign.params.\"{key}\" = {v!r}: {exc}") from None
        axes.append([(key, _plain(v)) for v in _distinct(coerced, f"campaign.params.\"{key}\"")])
    points = tuple(Point(items) for items in itertools.product(*axes))

    builds = []
    for model in models:
        for point in points:
            overrides = _merge(base, point.nested())
            try:  # a factory that sets a value itself would run another one: refused
                spec = model_spec(model, overrides=overrides)
            except CogsymError as exc:
                where = f"parameter point {point.label()}" if model in str(exc) else f"model {model!r} at {point.label()}"
                raise ParameterError(f"campaign, {where}: {exc}") from None
            if engine == "mujoco" and not isinstance(spec.robot, UrdfArm):
                raise ParameterError(f"campaign.plant.engine = \"mujoco\": model {model!r} is not declared from a URDF "
                                     "(UrdfArm.from_urdf), so MuJoCo cannot load it")
            if masses_rel and not spec.robot.has_link_dynamics():
                raise ParameterError(f"campaign.plant.masses_rel = {masses_rel:g}: model {model!r} does not give its "
                                     "links' dynamics (Robot.link_dynamics), so its plant's masses cannot be scaled")
            builds.append(Build(model, point, overrides, tuple(b.name for b in spec.barriers),
                                tuple(bool(b.hard) for b in spec.barriers), spec.robot.n))
    camp = Campaign(name=name, source=source, models=models, points=points, scenarios=scenarios, methods=methods,
                    humans=humans, tau_h_max=taus, seeds=seeds, samples=samples, seed=seed, batch_size=batch_size,
                    max_runs=max_runs,
                    masses_rel=masses_rel, masses=masses, engine=engine, base={k: dict(v) for k, v in base.items()},
                    builds=tuple(builds))
    if camp.product_size > INT64_MAX:  # a run's number is its position in the product (and numpy draws the sample)
        raise ParameterError(f"the campaign's product has {camp.product_size} runs ({' x '.join(map(str, camp.shape))}): "
                             f"its run numbers would pass the store's int64 (2^63 - 1); give fewer seeds or values")
    if samples is not None and samples > camp.product_size:
        raise ParameterError(f"campaign.samples = {samples} is more than the product's {camp.product_size} runs: "
                             "lower it, or remove it to run the whole product")
    return camp


def _model_name(m: Any) -> str:
    """A registered name as it is; ``path/file.py:function`` and ``path/arm.urdf`` with an absolute
    path (the runs may load it in worker processes started elsewhere)."""
    if not isinstance(m, str):
        raise ParameterError(f"campaign.models: {m!r} is not a model name")
    if m.endswith(".urdf"):  # an arm from its URDF alone, under its absolute path
        from cogsym.declare.registry import urdf_model_name

        return urdf_model_name({"urdf": m})
    module, sep, attr = m.rpartition(":")
    if sep and module.endswith(".py"):
        return f"{Path(module).resolve()}:{attr}"
    return m


def _merge(base: Mapping[str, Any], point: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    out = {sec: dict(values) for sec, values in base.items()}
    for sec, values in point.items():
        out.setdefault(sec, {}).update(values)
    return out
