"""Inference recipes: one TOML says which sampler, its settings, the stopping rule, the priors,
the discrepancy and the simulator options. Built-in defaults (the paper's) live here, so a recipe
only has to name what it changes.

Layout (``inference/smc-abc.toml``)::

    [sampler]                      # name + that sampler's options
    name = "smc-abc"
    particles = 512
    keep_fraction = 0.875
    [stop]                         # any of: target_discrepancy, min_unique_fraction,
    min_unique_fraction = 0.5      #   max_iterations, max_time_s, max_simulations
    [prior.speeds]                 # mm/ms: [low, high] = inferred, a number = fixed
    sheet = [0.25, 0.60]
    endo_sparse = [0.70, 1.50]
    endo_dense = [1.00, 1.90]
    fibre = 0.65
    normal = 0.48
    [prior]
    orderings = ["endo_dense >= endo_sparse"]
    [prior.electrodes]             # optional: infer a placement of V1-V6 (electrode_prior.py)
    shift_mm = 20                  #   ±20 mm per axis; rotation_deg, jitter_mm too
    [prior.roots]
    count_min = 3
    count_max = 9
    count_mean = 6.0
    count_std = 1.0                #   (or per ventricle: [prior.roots.lv], [prior.roots.rv],
                                   #   see purkinfer.pipeline.root_prior)
    [discrepancy]                  # name + options for purkinfer.discrepancy.make_discrepancy
    name = "paper-dtw"
    [simulator]                    # options of purkinfer.forward.Simulator, plus batch_size
    duration_ms = 150.0
    batch_size = 128
    [conduction]
    default = "pk200"              # models/conduction/<default>.toml unless --conduction is given
    [target]                       # crop = "qrs": cut a target's ST segment at its detected J point
    crop = "qrs"                   #   (default); "flat": cut only a flat tail (purkinfer.pipeline.targets)
    [demo]                         # only for `purkinfer demo`: the hidden ground truth
    spacing_mm = 3.0
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path

from .. import resources
from ..config import check_keys, number, read_toml, table
from ..errors import ConfigError, where
from ..forward.activation import SPEED_NAMES
from ..infer.priors import parse_ordering
from ..infer.samplers import make_sampler
from .electrode_prior import parse_electrode_prior
from .root_prior import DEFAULT_ROOTS, parse_root_prior
from .targets import CROP_MODES

#: The paper's speed prior, mm/ms: ranges are inferred, numbers are fixed (Taggart et al. 2000).
DEFAULT_SPEEDS = {"fibre": 0.65, "sheet": (0.25, 0.60), "normal": 0.48, "endo_dense": (1.00, 1.90), "endo_sparse": (0.70, 1.50)}
SIMULATOR_KEYS = {
    "duration_ms",
    "batch_size",
    "backend",
    "lowpass_hz",
    "filter_order",
    "zero_align",
    "eikonal_options",
    "lead_field_method",
    "normalise",
}
DEMO_KEYS = {"spacing_mm", "speeds", "roots_lv", "roots_rv", "seed"}
TOP_KEYS = {"sampler", "stop", "prior", "discrepancy", "simulator", "conduction", "target", "demo", "seed"}


@dataclass
class Recipe:
    """A validated recipe (see the module docstring for the TOML layout)."""

    sampler: str = "smc-abc"
    sampler_options: dict = field(default_factory=dict)
    stop: dict = field(default_factory=lambda: {"min_unique_fraction": 0.5})
    speeds: dict = field(default_factory=lambda: dict(DEFAULT_SPEEDS))
    orderings: list = field(default_factory=list)
    roots: dict = field(default_factory=lambda: dict(DEFAULT_ROOTS))
    discrepancy: dict = field(default_factory=lambda: {"name": "paper-dtw"})
    simulator: dict = field(default_factory=dict)
    conduction: str = "pk200"
    #: (low, high) ms: infer the extra delay of a partially blocked bundle (None: not inferred).
    bundle_delay_ms: tuple | None = None
    #: {electrode parameter: (low, high)} mm / degrees from ``[prior.electrodes]`` (empty: the
    #: electrodes are fixed); see :mod:`purkinfer.pipeline.electrode_prior`.
    electrodes: dict = field(default_factory=dict)
    #: how the target's end is cropped (:data:`purkinfer.pipeline.targets.CROP_MODES`).
    target_crop: str = "qrs"
    demo: dict = field(default_factory=dict)
    seed: int = 0
    source: str = "<built-in>"

    @property
    def inferred(self) -> tuple[str, ...]:
        """Inferred speed names, in SPEED_NAMES order."""
        return tuple(n for n in SPEED_NAMES if isinstance(self.speeds[n], tuple))

    @property
    def fixed(self) -> dict:
        """Speeds held fixed, name -> mm/ms (those the recipe gives as a number, not a [low, high] range)."""
        return {n: float(v) for n, v in self.speeds.items() if not isinstance(v, tuple)}

    def sampler_spec(self) -> dict:
        """Options for :func:`purkinfer.infer.make_sampler` (stop rule included)."""
        return {**copy.deepcopy(self.sampler_options), "stop": dict(self.stop)}

    def make_sampler(self):
        """The recipe's sampler with its options and stop rule (:func:`purkinfer.infer.make_sampler`)."""
        return make_sampler(self.sampler, self.sampler_spec(), self.source)

    @classmethod
    def from_toml(cls, path: str | Path) -> Recipe:
        """Recipe read from a TOML file (layout in the module docstring), validated as :meth:`from_dict`."""
        path = Path(path)
        src = str(path)
        data = read_toml(path, "recipe")
        return cls.from_dict(data, src)

    @classmethod
    def from_dict(cls, data: dict, source: str = "<in memory>") -> Recipe:
        """Recipe from the tables of a parsed TOML, on top of the built-in defaults, validated.

        Args:
            data: the top-level tables (``sampler``, ``stop``, ``prior``, ``discrepancy``, ``simulator``,
                ``conduction``, ``demo``) and ``seed``; unknown keys are an error.
            source: where the data come from (for error messages and :attr:`source`).

        Raises:
            ConfigError: for unknown keys or names, invalid values (speeds, intervals, orderings, the
                root prior), no inferred speed, or sampler settings that
                :func:`~purkinfer.infer.make_sampler` rejects.
        """
        check_keys(data, TOP_KEYS, source, what="table")
        if not isinstance(data, dict):
            raise ConfigError(f"{where(source, '<top level>')}: expected the recipe's tables, got {type(data).__name__}")
        recipe = cls(source=source)
        sampler = table(data, "sampler", source)
        recipe.sampler = _name(sampler.pop("name", "smc-abc"), source, "sampler.name")
        recipe.sampler_options = sampler
        if "stop" in data:
            recipe.stop = table(data, "stop", source)
        prior = table(data, "prior", source)
        check_keys(prior, ("speeds", "orderings", "roots", "bundle_delay_ms", "electrodes"), source, prefix="prior.")
        if "electrodes" in prior:
            recipe.electrodes = parse_electrode_prior(prior.pop("electrodes"), source)
        if "bundle_delay_ms" in prior:
            lo, hi = _interval(prior.pop("bundle_delay_ms"), "prior.bundle_delay_ms", source, "ms", low=0.0)
            recipe.bundle_delay_ms = (lo, hi)
        speeds = table(prior, "speeds", source, "prior.")
        orderings = prior.pop("orderings", [])
        if not isinstance(orderings, list) or not all(isinstance(o, str) for o in orderings):
            raise ConfigError(
                f"{where(source, 'prior.orderings')}: expected a list of strings such as "
                f"['endo_dense >= endo_sparse'], got {orderings!r}"
            )
        recipe.orderings = list(orderings)
        roots = table(prior, "roots", source, "prior.")
        for name, value in speeds.items():
            if name not in SPEED_NAMES:
                raise ConfigError(f"{where(source, 'prior.speeds.' + name)}: unknown speed; expected some of {list(SPEED_NAMES)}")
            recipe.speeds[name] = _speed(value, f"prior.speeds.{name}", source)
        if not recipe.inferred:
            raise ConfigError(f"{where(source, 'prior.speeds')}: no speed is inferred")
        recipe.roots = parse_root_prior(roots, source)  # one count, or [prior.roots.lv] / [prior.roots.rv]
        disc = table(data, "discrepancy", source) if "discrepancy" in data else {"name": "paper-dtw"}
        if not isinstance(disc.get("name"), str):
            raise ConfigError(f"{where(source, 'discrepancy.name')}: expected a discrepancy name")
        _check_discrepancy(disc, source, "discrepancy")
        recipe.discrepancy = disc
        simulator = table(data, "simulator", source)
        check_keys(simulator, SIMULATOR_KEYS, source, prefix="simulator.")
        recipe.simulator = simulator
        conduction = table(data, "conduction", source)
        check_keys(conduction, ("default",), source, prefix="conduction.")
        recipe.conduction = _name(conduction.get("default", "pk200"), source, "conduction.default")
        target = table(data, "target", source)
        check_keys(target, ("crop",), source, prefix="target.")
        recipe.target_crop = target.get("crop", "qrs")
        if recipe.target_crop not in CROP_MODES:
            raise ConfigError(f"{where(source, 'target.crop')}: expected one of {list(CROP_MODES)}, got {recipe.target_crop!r}")
        demo = table(data, "demo", source)
        check_keys(demo, DEMO_KEYS, source, prefix="demo.")
        recipe.demo = demo
        recipe.seed = number(data.get("seed", 0), source, "seed", integer=True, low=0)
        try:
            recipe.make_sampler()  # validates the sampler name, its options and the stop rule
        except ConfigError as exc:  # the sampler's own checks name the sampler, not the file
            if source in str(exc):
                raise
            raise ConfigError(f"{source}: {exc}") from None
        for text in recipe.orderings:
            parse_ordering(text, list(recipe.inferred), source)
        return recipe


def _check_discrepancy(spec: dict, source: str, field_name: str, in_sum: bool = False) -> None:
    """Every discrepancy name in ``spec`` (and in a sum's terms) must be registered and every option
    one its constructor takes (``weight`` too in a term of a sum, ``in_sum``)."""
    from ..discrepancy import available_discrepancies as available

    if spec.get("name") not in available():
        raise ConfigError(
            f"{where(source, field_name + '.name')}: unknown discrepancy "
            f"{spec.get('name')!r}; expected one of {list(available())}"
        )
    allowed = _discrepancy_options(spec["name"]) | {"name"} | ({"weight"} if in_sum else set())
    check_keys(spec, allowed, source, prefix=field_name + ".", what="discrepancy option")
    terms = spec.get("terms", []) if spec["name"] == "sum" else []
    if not isinstance(terms, list):
        raise ConfigError(f"{where(source, field_name + '.terms')}: expected a list of tables, got {terms!r}")
    for k, term in enumerate(terms):
        if not isinstance(term, dict):
            raise ConfigError(f"{where(source, f'{field_name}.terms[{k}]')}: expected a table")
        _check_discrepancy(term, source, f"{field_name}.terms[{k}]", in_sum=True)


def _discrepancy_options(name: str) -> set[str]:
    """The option names the registered discrepancy ``name`` takes: the keyword parameters of its
    constructor and, where it passes ``**kw`` on, of its base classes' constructors."""
    import inspect

    from ..discrepancy.base import _REGISTRY

    options: set[str] = set()
    for cls in _REGISTRY[name].__mro__:
        init = cls.__dict__.get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters.values()
        options |= {p.name for p in params if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)} - {"self", "target"}
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            break
    return options


def _name(value, source: str, field_name: str) -> str:
    """A non-empty string setting (a sampler or configuration name)."""
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where(source, field_name)}: expected a name (a non-empty string), got {value!r}")
    return value


def _interval(value, field_name, source, unit, low=None):
    """[low, high] with low < high, both finite (and >= ``low``)."""
    if not (isinstance(value, (list, tuple)) and len(value) == 2):
        raise ConfigError(f"{where(source, field_name)}: expected [low, high] in {unit}, got {value!r}")
    lo = number(value[0], source, field_name, low=low, unit=unit)
    hi = number(value[1], source, field_name, unit=unit)
    if not lo < hi:
        raise ConfigError(f"{where(source, field_name)}: expected low < high, got {value!r}")
    return lo, hi


def _speed(value, field_name, source):
    if isinstance(value, (list, tuple)):
        if len(value) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ConfigError(f"{where(source, field_name)}: expected [low, high] in mm/ms, got {value!r}")
        lo, hi = float(value[0]), float(value[1])
        if not (0 < lo < hi and math.isfinite(hi)):
            raise ConfigError(f"{where(source, field_name)}: expected 0 < low < high (mm/ms), got {value!r}")
        return (lo, hi)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{where(source, field_name)}: expected a positive speed (mm/ms) or [low, high], got {value!r}")
    return float(value)


#: The recipe ``purkinfer infer`` and ``purkinfer demo`` use when none is given.
DEFAULT_RECIPE = "quick"


def load_recipe(spec: str | Path | None = None) -> Recipe:
    """A recipe from a TOML path or a shipped recipe's name (``"quick"``, ``"smc-abc"``, ...);
    None: the shipped ``quick`` recipe."""
    return Recipe.from_toml(resources.resolve("recipes", DEFAULT_RECIPE if spec is None else spec, "recipe"))


def load_conduction(spec, recipe: Recipe | None = None):
    """A :class:`~purkinfer.conduction.ConductionConfig` from a TOML path or a shipped
    configuration's name (``"pk200"``, ``"pk400"``, ``"simultaneous"``); None: the recipe's."""
    from ..conduction import ConductionConfig

    if spec is None:
        spec = recipe.conduction if recipe is not None else "pk200"
    if isinstance(spec, ConductionConfig):
        return spec
    return ConductionConfig.from_toml(resources.resolve("conduction", spec, "conduction"))
