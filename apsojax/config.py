"""One YAML file for everything a user may set: tracker, fitness, swarm, APSO, HPSO, image cues and body.

```yaml
tracker: {method: apso, n_particles: 10, ...}   # TrackerConfig (static: changing one recompiles)
fitness: {silhouette: symmetric, ...}           # FitnessConfig (static)
pso:     {c1: 2.0, c2: 2.0, ...}                # PSOParams (arrays: no recompilation)
apso:    {w0: 0.5, w1: 1.2, w2: 2.0, thresholds: null}
hpso:    {inertia: 2.0, range_scale: 1.0, bound_factor: 2.0}
apf:     {survival: 0.5, spread: 0.1}           # the annealed particle filter baseline (arrays)
observe: {diff_threshold: 18.0, ...}            # ObserveConfig (host side)
initialise: {window: 10, ...}                   # the self-initialisation (without ground truth): InitSettings
body: null                                      # BodyDims YAML, or null: estimate from the ground truth
```

Every section and key is optional; a missing one takes its default, the paper's value where the paper gives
one (Ivekovic et al. 2010, §3 and §7: 10 particles, c1 = c2 = 2, A = 2, Δα = ln(20)/60, stop at w = 0.1,
w0/w1/w2 = 0.5/1.2/2.0). `apsojax/configs/default.yaml` lists every key with its meaning.
A bad section, key or value raises :class:`ConfigError` with one line naming the file, the key path and what
is allowed. Relative paths in a file are relative to that file's folder.

The schema is derived from the typed dataclasses each section builds (:data:`SECTION_TYPES`): a key per
field, its default the field's default, its allowed values from the annotation (``Literal[...]``: those
values; ``bool``, ``int``, ``float``) and the field's metadata: ``{"ge": x}`` / ``{"gt": x}`` lower bound,
``{"le": x}`` upper bound, ``{"inf": True}`` (a float that may be ``.inf``, or null for it) and
``{"path": True}`` (a ``str | None`` file path, relative to the file that names it). A field of any other
type is an error at import, so a new setting cannot be added without saying what it accepts.
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import math
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import yaml

from . import adaptive
from .fitness import FitnessConfig
from .initialise import InitConfig
from .observe import ObserveConfig
from .pso import PSOParams
from .track import TrackerConfig, TrackerParams
from .yamlio import load_yaml

__all__ = [
    "ConfigError",
    "RunConfig",
    "PSOSettings",
    "APSOSettings",
    "HPSOSettings",
    "APFSettings",
    "load_config",
    "dump_config",
    "DEFAULT_CONFIG",
    "SECTIONS",
    "SECTION_TYPES",
    "SCHEMA",
    "METHODS",
]

DEFAULT_CONFIG = Path(__file__).parent / "configs" / "default.yaml"
"""The bundled, commented configuration (every key at its default)."""


class ConfigError(ValueError):
    """A configuration file or override has an unknown section or key, or a value that is not allowed."""


# --------------------------------------------------------------------------------------------------- settings

_PSO = {f.name: f.default for f in dataclasses.fields(PSOParams)}  # the swarm's own defaults (§3, §7)
_CREATE = {
    k: p.default for k, p in inspect.signature(TrackerParams.create).parameters.items() if p.default is not p.empty
}  # the tracker's own defaults (a KeyError below if one goes)
_ONLINE = {
    k: p.default
    for k, p in inspect.signature(adaptive.OnlineParams.create).parameters.items()
    if p.default is not p.empty
}  # the online rule's defaults


def _setting(default, **metadata):
    return dataclasses.field(default=default, metadata=metadata)


@dataclasses.dataclass(frozen=True)
class PSOSettings:
    """Swarm coefficients (§3, eq. 1 and 2); defaults from :class:`apsojax.pso.PSOParams`."""

    c1: float = _setting(_PSO["c1"], ge=0)
    c2: float = _setting(_PSO["c2"], ge=0)
    delta_alpha: float = _setting(_PSO["delta_alpha"], gt=0)
    inertia_stop: float = _setting(_PSO["inertia_stop"], gt=0)
    vmax_fraction: float = _setting(_PSO["vmax_fraction"], gt=0, inf=True)

    def params(self) -> PSOParams:
        return PSOParams(**dataclasses.asdict(self))


@dataclasses.dataclass(frozen=True)
class APSOSettings:
    """APSO's starting inertias (§6, §7: :data:`apsojax.adaptive.W0` ...), its threshold rule (``online``:
    running statistics of the run's own qualities, see :mod:`apsojax.adaptive`; ``fixed``: §6.2), the path
    of the fixed rule's τ0/τ1 file (None: the bundled default) and the online rule's coefficients (the
    running statistics are also the lost-track test's)."""

    w0: float = _setting(adaptive.W0, gt=0)
    w1: float = _setting(adaptive.W1, gt=0)
    w2: float = _setting(adaptive.W2, gt=0)
    rule: Literal["online", "fixed"] = "online"
    thresholds: str | None = _setting(None, path=True)
    online_rate: float = _setting(_ONLINE["rate"], gt=0, le=1)
    online_k1: float = _setting(_ONLINE["k1"], ge=0)
    online_k0: float = _setting(_ONLINE["k0"], ge=0)
    online_floor: float = _setting(_ONLINE["floor"], gt=0)
    online_prior: float = _setting(_ONLINE["prior"], gt=0)
    online_clip: float = _setting(_ONLINE["clip"], gt=0)
    escape_scale: float = _setting(_CREATE["escape_scale"], ge=0)

    def stats(self) -> adaptive.OnlineParams:
        return adaptive.OnlineParams.create(
            self.online_rate, self.online_k1, self.online_k0, self.online_floor, self.online_prior, self.online_clip
        )


@dataclasses.dataclass(frozen=True)
class HPSOSettings:
    """HPSO's (and the flat PSO baseline's) starting inertia A (§5, §7), and for every method a search-range
    multiplier, the search bounds' reach, the motion model's coefficients, the box growth after large motion
    and the lost-track test and recovery (see :mod:`apsojax.track`); defaults from
    :meth:`apsojax.track.TrackerParams.create`."""

    inertia: float = _setting(_CREATE["hpso_inertia"], gt=0)
    range_scale: float = _setting(_CREATE["range_scale"], gt=0)
    bound_factor: float = _setting(_CREATE["bound_factor"], gt=0, inf=True)
    damping: float = _setting(_CREATE["damping"], ge=0, le=1)
    motion_rate: float = _setting(_CREATE["motion_rate"], gt=0, le=1)
    box_growth: float = _setting(_CREATE["box_growth"], ge=0)
    box_cap: float = _setting(_CREATE["box_cap"], ge=0)
    lost_k: float = _setting(_CREATE["lost_k"], gt=0, inf=True)
    lost_floor: float = _setting(_CREATE["lost_floor"], ge=0)
    lost_warmup: int = _setting(_CREATE["lost_warmup"], ge=1)
    recover_scale: float = _setting(_CREATE["recover_scale"], gt=0)
    velocity_gain: float = _setting(_CREATE["velocity_gain"], ge=0, le=2)
    anchor_gain: float = _setting(_CREATE["anchor_gain"], ge=0, le=1)
    anchor_radius: float = _setting(_CREATE["anchor_radius"], gt=0)
    trunk_inertia: float = _setting(_CREATE["trunk_inertia"], gt=0, le=2)
    motion_prior: float = _setting(_CREATE["motion_prior"], ge=0)
    motion_prior_scale: float = _setting(_CREATE["motion_prior_scale"], gt=0, inf=True)


@dataclasses.dataclass(frozen=True)
class APFSettings:
    """The annealed particle filter's coefficients (`apsojax.apf`): the target survival rate α per layer and
    the layer-0 noise as a fraction of each DOF's half-range; defaults from
    :meth:`apsojax.track.TrackerParams.create`."""

    survival: float = _setting(_CREATE["apf_survival"], gt=0, le=1)
    spread: float = _setting(_CREATE["apf_spread"], gt=0)


_INIT = InitConfig()


@dataclasses.dataclass(frozen=True)
class InitSettings:
    """The self-initialisation's settings a run may change (`apsojax.initialise.InitConfig`, whose defaults they
    take; its other fields keep theirs): the window fit of the lengths (`apsojax.bodyfit`) and the seed."""

    window: int = _setting(_INIT.window, ge=0)
    window_trials: int = _setting(_INIT.window_trials, ge=1)
    window_search: Literal["parabolic", "coordinate"] = _INIT.window_search  # apsojax.bodyfit.SEARCHES
    seed: int = _setting(_INIT.seed, ge=0)

    def init_config(self) -> InitConfig:
        """`apsojax.initialise.DEFAULT_CONFIG` with these settings."""
        from .initialise import DEFAULT_CONFIG  # read when called (a caller may have replaced it)

        return dataclasses.replace(DEFAULT_CONFIG, **dataclasses.asdict(self))


SECTION_TYPES: dict[str, type] = {
    "tracker": TrackerConfig,
    "fitness": FitnessConfig,
    "pso": PSOSettings,
    "apso": APSOSettings,
    "hpso": HPSOSettings,
    "apf": APFSettings,
    "observe": ObserveConfig,
    "initialise": InitSettings,
}
"""The dataclass each section's keys are the fields of (`tracker` without its nested `fitness`)."""


# ------------------------------------------------------------------------------------------------------ schema


_INT_MAX = 2**31 - 1  # every integer setting is an int32 on the device or a count far below this
_FLOAT32_MAX = 3.4028234663852886e38


@dataclasses.dataclass(frozen=True)
class _Key:
    kind: str  # "choice" | "int" | "float" | "bool" | "path"
    choices: tuple = ()
    lo: float | None = None
    lo_open: bool = False  # strictly greater than `lo`
    hi: float | None = None
    allow_inf: bool = False

    @classmethod
    def of(cls, owner: type, f: dataclasses.Field, hint) -> "_Key":
        """The key of field ``f`` of ``owner``, from its annotation ``hint`` and its metadata."""
        m = dict(f.metadata)
        if typing.get_origin(hint) is Literal:
            return cls("choice", typing.get_args(hint))
        if hint is bool:
            return cls("bool")
        if hint in (int, float):
            unknown = set(m) - {"ge", "gt", "le", "inf"}
            if unknown or ("ge" in m and "gt" in m):
                raise TypeError(f"{owner.__name__}.{f.name}: bad schema metadata {m}")
            lo = m.get("gt", m.get("ge"))
            return cls(hint.__name__, lo=lo, lo_open="gt" in m, hi=m.get("le"), allow_inf=bool(m.get("inf")))
        if m.get("path") and hint == (str | None):
            return cls("path")
        raise TypeError(f"{owner.__name__}.{f.name}: no configuration schema for {hint!r} (see apsojax.config)")

    def allowed(self) -> str:
        if self.kind == "choice":
            return "one of " + ", ".join(map(str, self.choices))
        if self.kind == "bool":
            return "true or false"
        if self.kind == "path":
            return "a file path or null"
        what = "an integer" if self.kind == "int" else "a number"
        parts = []
        if self.lo is not None:
            parts.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi is not None:
            parts.append(f"<= {self.hi:g}")
        if self.allow_inf:
            parts.append(".inf or null for none")
        return what + (" " + ", ".join(parts) if parts else "")

    def check(self, value: Any) -> Any:
        """The normalised value, or raise ValueError with what is allowed."""
        bad = ValueError(f"must be {self.allowed()}, got {value!r:.80}")
        if self.kind == "choice":
            if not any(value == c and type(value) is type(c) for c in self.choices):
                raise bad
            return value
        if self.kind == "bool":
            if not isinstance(value, bool):
                raise bad
            return value
        if self.kind == "path":
            if value is None:
                return None
            if not isinstance(value, str) or not value.strip():
                raise bad
            return value
        if self.kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise bad
            x: Any = int(value)
            if abs(x) > _INT_MAX:
                raise ValueError(f"must be {self.allowed()} (and at most {_INT_MAX:,}), got {value!r:.80}")
        else:
            if value is None and self.allow_inf:
                return math.inf
            if isinstance(value, str):  # PyYAML reads 1e-3 (no dot) as text
                try:
                    value = float(value)
                except ValueError:
                    raise bad from None
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise bad
            try:
                x = float(value)
            except OverflowError:  # an int beyond float64
                raise bad from None
            if math.isnan(x) or (math.isinf(x) and not (self.allow_inf and x > 0)):
                raise bad
            if math.isfinite(x) and abs(x) > _FLOAT32_MAX:  # would be inf on the device
                raise ValueError(f"must be {self.allowed()} (and within float32, |x| <= 3.4e38), got {value!r:.80}")
        if self.lo is not None and (x < self.lo or (self.lo_open and x == self.lo)):
            raise bad
        if self.hi is not None and x > self.hi:
            raise bad
        return x


def _schema(cls: type) -> dict[str, _Key]:
    """One :class:`_Key` per field of the dataclass ``cls`` (nested dataclass fields are sections of their own)."""
    hints = typing.get_type_hints(cls)
    return {
        f.name: _Key.of(cls, f, hints[f.name])
        for f in dataclasses.fields(cls)
        if not dataclasses.is_dataclass(hints[f.name])
    }


SCHEMA: dict[str, dict[str, _Key]] = {name: _schema(cls) for name, cls in SECTION_TYPES.items()}
TOP_LEVEL_KEYS = {"body": _Key("path")}
SECTIONS = tuple(SCHEMA)
METHODS: tuple[str, ...] = SCHEMA["tracker"]["method"].choices
"""The tracking methods (`TrackerConfig.method`'s Literal): for command-line choices."""


def _closest(word: str, options, prefix: str = "") -> str:
    best = difflib.get_close_matches(word, list(options), n=1, cutoff=0.5)
    return f" (did you mean '{prefix}{best[0]}'?)" if best else ""


# ------------------------------------------------------------------------------------------------------ config


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything one run is configured with (frozen, comparable; `source` is not compared).

    - `tracking`: :class:`apsojax.track.TrackerConfig` (its `fitness` is the `fitness:` section).
    - `observe`: :class:`apsojax.observe.ObserveConfig`.
    - `pso`, `apso`, `hpso`, `apf`: the coefficients that go into :class:`apsojax.track.TrackerParams`.
    - `initialise`: :class:`InitSettings`, the self-initialisation's (a sequence without ground truth).
    - `body`: path of a BodyDims YAML, or None to estimate the body from the sequence's ground truth.
    - `source`: the file the configuration was read from (None: defaults and overrides only).
    """

    tracking: TrackerConfig = TrackerConfig()
    observe: ObserveConfig = ObserveConfig()
    pso: PSOSettings = PSOSettings()
    apso: APSOSettings = APSOSettings()
    hpso: HPSOSettings = HPSOSettings()
    apf: APFSettings = APFSettings()
    initialise: InitSettings = InitSettings()
    body: str | None = None
    source: str | None = dataclasses.field(default=None, compare=False)

    @property
    def method(self) -> str:
        return self.tracking.method

    @property
    def fitness(self) -> FitnessConfig:
        return self.tracking.fitness

    def sections(self) -> dict[str, Any]:
        """Each section's dataclass instance (the schema's keys are its fields, see :data:`SECTION_TYPES`)."""
        return {
            "tracker": self.tracking,
            "fitness": self.tracking.fitness,
            "pso": self.pso,
            "apso": self.apso,
            "hpso": self.hpso,
            "apf": self.apf,
            "observe": self.observe,
            "initialise": self.initialise,
        }

    def to_dict(self) -> dict[str, Any]:
        """The nested mapping `load_config` reads (every key, paths absolute)."""
        out: dict[str, Any] = {n: {k: getattr(obj, k) for k in SCHEMA[n]} for n, obj in self.sections().items()}
        return out | {"body": self.body}

    def replace(self, overrides: Mapping[str, Any]) -> "RunConfig":
        """A copy with `overrides` (nested ``{"tracker": {"method": "hpso"}}`` or dotted ``{"tracker.method":
        "hpso"}``) applied and checked."""
        return _build(self.to_dict(), None, overrides, self.source)

    def thresholds(self) -> adaptive.Thresholds:
        """APSO's τ0/τ1: the `apso.thresholds` file, or the bundled ones for this fitness and scoring."""
        if self.apso.thresholds is not None:
            return adaptive.Thresholds.from_yaml(self.apso.thresholds)
        return adaptive.default_thresholds(self.fitness.silhouette, self.tracking.scoring)

    def body_dims(self):
        """The `body` file's dimensions (a known subject), or None: estimate them from the sequence."""
        from .body import BodyDims

        return None if self.body is None else BodyDims.from_yaml(self.body)

    def params(self, n_steps: int, thresholds: adaptive.Thresholds | None = None) -> TrackerParams:
        """The :class:`apsojax.track.TrackerParams` of this configuration for a hierarchy of ``n_steps`` (the one
        mapping from configuration to parameters); ``thresholds`` overrides APSO's τ0/τ1."""
        rule = "fixed" if thresholds is not None else self.apso.rule
        if self.method == "apso" and rule == "fixed" and thresholds is None:
            thresholds = self.thresholds()
            if len(thresholds.tau0) != n_steps:
                where = self.apso.thresholds or "the bundled thresholds"
                raise ConfigError(
                    f"{where}: APSO thresholds for {len(thresholds.tau0)} steps, but the hierarchy has {n_steps} "
                    f"(apso.thresholds{' in ' + self.source if self.source else ''}); derive them with "
                    "`apsojax thresholds SEQ`"
                )
        return TrackerParams.create(
            thresholds if self.method == "apso" else None,
            n_steps,
            levels=(self.apso.w0, self.apso.w1, self.apso.w2),
            hpso_inertia=self.hpso.inertia,
            range_scale=self.hpso.range_scale,
            bound_factor=self.hpso.bound_factor,
            pso_params=self.pso.params(),
            apf_survival=self.apf.survival,
            apf_spread=self.apf.spread,
            rule=rule if self.method == "apso" else None,
            stats=self.apso.stats(),
            damping=self.hpso.damping,
            motion_rate=self.hpso.motion_rate,
            box_growth=self.hpso.box_growth,
            box_cap=self.hpso.box_cap,
            lost_k=self.hpso.lost_k,
            lost_floor=self.hpso.lost_floor,
            lost_warmup=self.hpso.lost_warmup,
            recover_scale=self.hpso.recover_scale,
            velocity_gain=self.hpso.velocity_gain,
            anchor_gain=self.hpso.anchor_gain,
            anchor_radius=self.hpso.anchor_radius,
            trunk_inertia=self.hpso.trunk_inertia,
            escape_scale=self.apso.escape_scale,
            motion_prior=self.hpso.motion_prior,
            motion_prior_scale=self.hpso.motion_prior_scale,
        )

    def tracker(self, seq, *, frame: int = 0, pose=None, dims=None, hierarchy=None):
        """A :class:`apsojax.driver.Tracker` for ``seq``: the body from ``dims`` (a `BodyDims`), else the `body`
        file, else estimated from the ground truth at ``frame`` with its radii calibrated to that frame's images
        at ``pose`` (default: the ground truth's IK) — :func:`apsojax.calibrate.resolve_body` decides.
        ``tracker.dims`` is what it tracks with."""
        from .driver import Tracker

        dims = self.body_dims() if dims is None else dims
        h = self.tracking.hierarchy() if hierarchy is None else hierarchy
        return Tracker.for_sequence(
            seq,
            self.tracking,
            dims=dims,
            frame=frame,
            pose=pose,
            hierarchy=h,
            observe_config=self.observe,
            params=self.params(h.n_steps),
        )


# ----------------------------------------------------------------------------------------------------- loading


def _read_file(path: Path) -> dict[str, Any]:
    data = load_yaml(path, ConfigError, "configuration file")
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"{path}: expected a mapping of sections ({', '.join(SECTIONS)}, body), got {type(data).__name__}"
        )
    return data


def _nest(source: str, flat: Mapping[str, Any]) -> dict[str, Any]:
    """Overrides given as ``{"a.b": v}`` and/or ``{"a": {"b": v}}`` as one nested mapping."""
    out: dict[str, Any] = {}
    for k, v in flat.items():
        if not isinstance(k, str):
            raise ConfigError(f"{source}: keys must be text, got {k!r}")
        head, _, rest = k.partition(".")
        if rest:
            sec = out.setdefault(head, {})
            if not isinstance(sec, dict):
                raise ConfigError(f"{source}: '{head}' is given both as a value and as a section")
            sec[rest] = v
        elif isinstance(v, Mapping) and head in SCHEMA:
            out.setdefault(head, {}).update(v)
        else:
            out[head] = v
    return out


def _merge(into: dict[str, Any], data: Mapping[str, Any], source: str, base: Path | None, origin: dict) -> None:
    """Check ``data``'s keys and values and write them into ``into``; ``origin`` records each key's source."""
    for name, value in data.items():
        if name in TOP_LEVEL_KEYS:
            try:
                v = TOP_LEVEL_KEYS[name].check(value)
            except ValueError as e:
                raise ConfigError(f"{source}: {name}: {e}") from None
            into[name] = _resolve(v, base)
            origin[name] = source
            continue
        if name not in SCHEMA:
            valid = ", ".join([*SECTIONS, *TOP_LEVEL_KEYS])
            raise ConfigError(
                f"{source}: unknown section '{name}'{_closest(str(name), [*SECTIONS, *TOP_LEVEL_KEYS])}; "
                f"valid sections: {valid}"
            )
        if value is None:
            continue
        if not isinstance(value, Mapping):
            raise ConfigError(
                f"{source}: {name}: expected a mapping of keys ({', '.join(SCHEMA[name])}), got {value!r:.60}"
            )
        for key, v in value.items():
            path = f"{name}.{key}"
            spec = SCHEMA[name].get(key)
            if spec is None:
                elsewhere = [s for s in SCHEMA if key in SCHEMA[s]]
                hint = (
                    f" (it belongs in '{elsewhere[0]}.{key}')"
                    if elsewhere
                    else _closest(str(key), SCHEMA[name], name + ".")
                )
                raise ConfigError(
                    f"{source}: unknown key '{path}'{hint}; valid keys of '{name}': {', '.join(SCHEMA[name])}"
                )
            try:
                v = spec.check(v)
            except ValueError as e:
                raise ConfigError(f"{source}: {path}: {e}") from None
            into[name][key] = _resolve(v, base) if spec.kind == "path" else v
            origin[path] = source


def _resolve(value, base: Path | None):
    if value is None:
        return None
    p = Path(value).expanduser()
    if not p.is_absolute():
        p = (base if base is not None else Path.cwd()) / p
    return str(p.resolve())


def _build(
    data: dict[str, Any],
    file_data: Mapping | None,
    overrides: Mapping | None,
    source: str | None,
    base: Path | None = None,
) -> RunConfig:
    merged = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    origin: dict[str, str] = {}
    if file_data:
        _merge(merged, file_data, source or "config", base, origin)
    if overrides:
        _merge(merged, _nest("overrides", overrides), "overrides", None, origin)
    where = lambda key: origin.get(key, source or "defaults")  # noqa: E731

    a, p, h = merged["apso"], merged["pso"], merged["hpso"]
    if not a["w0"] < a["w1"] < a["w2"]:
        raise ConfigError(
            f"{where('apso.w0')}: apso.w0 < apso.w1 < apso.w2 is required (§6), got "
            f"{a['w0']:g}, {a['w1']:g}, {a['w2']:g}"
        )
    if a["w0"] <= p["inertia_stop"]:
        raise ConfigError(
            f"{where('apso.w0')}: apso.w0 must be above pso.inertia_stop ({p['inertia_stop']:g}), "
            f"or its searches make no move; got {a['w0']:g}"
        )
    if h["inertia"] <= p["inertia_stop"]:
        raise ConfigError(
            f"{where('hpso.inertia')}: hpso.inertia must be above pso.inertia_stop "
            f"({p['inertia_stop']:g}); got {h['inertia']:g}"
        )
    # NOTE: a thresholds file is the fixed rule's: naming one selects that rule unless apso.rule says otherwise
    if a["thresholds"] is not None and "apso.rule" not in origin:
        a["rule"] = "fixed"
    if (
        a["thresholds"] is not None
        and a["rule"] == "online"
        and origin.get("apso.thresholds") == origin.get("apso.rule")
    ):
        raise ConfigError(
            f"{where('apso.thresholds')}: apso.thresholds is read by apso.rule: fixed only, and apso.rule is online"
        )
    if a["online_k1"] > a["online_k0"]:
        raise ConfigError(
            f"{where('apso.online_k1')}: apso.online_k1 <= apso.online_k0 is required (tau0 <= tau1), got "
            f"{a['online_k1']:g} > {a['online_k0']:g}"
        )
    o = merged["observe"]
    if o["shadow_lo"] > o["shadow_hi"]:
        raise ConfigError(
            f"{where('observe.shadow_lo')}: observe.shadow_lo must be <= observe.shadow_hi, got "
            f"{o['shadow_lo']:g} > {o['shadow_hi']:g}"
        )
    # files named by the configuration: checked now, so a run does not fail after its first frames
    if a["thresholds"] is not None:
        try:
            adaptive.Thresholds.from_yaml(a["thresholds"])
        except adaptive.ThresholdError as e:
            raise ConfigError(f"{where('apso.thresholds')}: apso.thresholds: {e}") from None
    if merged["body"] is not None:
        from .body import BodyDims, BodyError

        try:
            BodyDims.from_yaml(merged["body"])
        except BodyError as e:
            raise ConfigError(f"{where('body')}: body: {e}") from None
    try:
        fitness = FitnessConfig(**merged["fitness"])
        tracking = TrackerConfig(fitness=fitness, **merged["tracker"])
        cfg = RunConfig(
            tracking=tracking,
            observe=ObserveConfig(**merged["observe"]),
            pso=PSOSettings(**p),
            apso=APSOSettings(**a),
            hpso=HPSOSettings(**h),
            apf=APFSettings(**merged["apf"]),
            initialise=InitSettings(**merged["initialise"]),
            body=merged["body"],
            source=source,
        )
    except (TypeError, ValueError) as e:  # the dataclasses' own checks, should the schema miss one
        raise ConfigError(f"{source or 'config'}: {e}") from None
    return cfg


def load_config(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> RunConfig:
    """Read a configuration file (None: the defaults) and apply ``overrides`` (nested or dotted keys).

    Raises :class:`ConfigError` with one line naming the file, the key path and what is allowed.
    """
    file_data, source, base = None, None, None
    if path is not None:
        path = Path(path).expanduser()
        file_data = _read_file(path)
        source, base = str(path), path.resolve().parent
    return _build(RunConfig().to_dict(), file_data, overrides, source, base)


def dump_config(config: RunConfig) -> str:
    """``config`` as YAML text that `load_config` reads back to an equal configuration."""
    head = "# apsojax run configuration (every key; see apsojax/configs/default.yaml for their meaning)\n"
    if config.source:
        head += f"# read from {config.source}\n"
    return head + yaml.safe_dump(config.to_dict(), sort_keys=False, default_flow_style=False)
