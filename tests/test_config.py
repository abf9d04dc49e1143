"""The YAML configuration: defaults are the paper's values, dump/load round-trips, bad input gives one clear line."""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from typing import Literal

import numpy as np
import pytest
import yaml

from apsojax import adaptive, pso
from apsojax.adaptive import default_thresholds
from apsojax.body import SEGMENT_NAMES, BodyDims
from apsojax.config import (
    DEFAULT_CONFIG,
    METHODS,
    SCHEMA,
    SECTION_TYPES,
    ConfigError,
    RunConfig,
    _schema,
    dump_config,
    load_config,
)
from apsojax.track import TrackerConfig


def _write(tmp_path, text: str, name: str = "run.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_defaults_are_the_papers_values():
    cfg = load_config()
    assert cfg == RunConfig()
    t = cfg.tracking
    assert (t.method, t.n_particles, t.predict) == ("apso", 10, "none")  # §7: 10 particles
    assert (cfg.pso.c1, cfg.pso.c2) == (2.0, 2.0)  # §3: c1 = c2 = 2
    assert cfg.pso.inertia_stop == 0.1 and math.isinf(cfg.pso.vmax_fraction)
    assert cfg.pso.delta_alpha == pytest.approx(math.log(10 * 2.0) / 60)  # Δα = ln(10 A)/C, A = 2, C = 60
    assert int(pso.n_iterations(cfg.hpso.inertia, cfg.pso.delta_alpha, cfg.pso.inertia_stop)) == 60
    assert (cfg.apso.w0, cfg.apso.w1, cfg.apso.w2) == (0.5, 1.2, 2.0)  # §7
    assert cfg.hpso.inertia == 2.0 and cfg.hpso.range_scale == 1.0
    assert cfg.apso.thresholds is None and cfg.body is None


def test_params_is_the_one_mapping_to_tracker_params(tmp_path):
    th = default_thresholds("paper", "whole")
    cfg = RunConfig(tracking=TrackerConfig(scoring="whole"))  # as the Tracker builds it: other sections default
    p = cfg.params(12)
    np.testing.assert_allclose(np.asarray(p.levels), [adaptive.W0, adaptive.W1, adaptive.W2])
    assert bool(p.online) and np.all(np.isneginf(np.asarray(p.tau1)))  # the online rule: no fixed thresholds
    assert float(p.stats.k1) == cfg.apso.online_k1 and float(p.lost_k) == cfg.hpso.lost_k
    p = dataclasses.replace(cfg, apso=dataclasses.replace(cfg.apso, rule="fixed")).params(12)  # §6.2: bundled
    assert not bool(p.online)
    np.testing.assert_allclose(np.asarray(p.tau1), default_thresholds("symmetric", "whole").tau1, rtol=1e-6)
    assert float(p.hpso_inertia) == 2.0 and float(p.bound_factor) == 2.0 and float(p.pso.c1) == 2.0
    given = cfg.params(12, thresholds=th)  # given thresholds win, with the fixed rule
    np.testing.assert_allclose(np.asarray(given.tau0), th.tau0, rtol=1e-6)
    assert not bool(given.online)
    hp = load_config(None, {"tracker.method": "hpso", "hpso.inertia": 1.5, "pso.c2": 1.0}).params(12, thresholds=th)
    assert np.all(np.isneginf(np.asarray(hp.tau0))) and float(hp.hpso_inertia) == 1.5 and float(hp.pso.c2) == 1.0
    assert float(p.motion_prior) == np.float32(0.01) and float(p.prior_inv_c2) == 1.0  # λ = 0.01, c = 1
    assert float(load_config(None, {"hpso.motion_prior": 0.004}).params(12).motion_prior) == np.float32(0.004)


def test_schema_is_derived_from_the_typed_configuration():
    for name, cls in SECTION_TYPES.items():
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if name == "tracker" and f.name == "fitness":
                assert f.name not in SCHEMA[name]  # its own section
                continue
            key, hint = SCHEMA[name][f.name], hints[f.name]
            if typing.get_origin(hint) is Literal:
                assert key.choices == typing.get_args(hint)
            assert RunConfig().to_dict()[name][f.name] == f.default  # defaults: the dataclasses' own
    assert METHODS == typing.get_args(typing.get_type_hints(TrackerConfig)["method"])
    assert SCHEMA["fitness"]["surface_points"].lo == len(SEGMENT_NAMES)  # one sample per cone
    assert (RunConfig().apso.w0, RunConfig().apso.w1, RunConfig().apso.w2) == (adaptive.W0, adaptive.W1, adaptive.W2)


def test_a_new_setting_is_checked_by_its_annotation_and_metadata():
    @dataclasses.dataclass(frozen=True)
    class Toy:
        mode: Literal["a", "b", "new"] = "a"
        count: int = dataclasses.field(default=3, metadata={"ge": 2})
        rate: float = dataclasses.field(default=0.5, metadata={"gt": 0, "le": 1})
        reach: float = dataclasses.field(default=math.inf, metadata={"gt": 0, "inf": True})

    s = _schema(Toy)
    assert s["mode"].check("new") == "new"
    with pytest.raises(ValueError, match=r"must be one of a, b, new, got 'c'"):
        s["mode"].check("c")
    with pytest.raises(ValueError, match=r"must be an integer >= 2, got 1"):
        s["count"].check(1)
    with pytest.raises(ValueError, match=r"must be a number > 0, <= 1, got 0"):
        s["rate"].check(0)
    assert math.isinf(s["reach"].check(None)) and s["reach"].check(3) == 3.0

    @dataclasses.dataclass(frozen=True)
    class Untyped:
        names: list = dataclasses.field(default_factory=list)

    with pytest.raises(TypeError, match=r"Untyped.names: no configuration schema"):
        _schema(Untyped)
    with pytest.raises(TypeError, match=r"Bad.n: bad schema metadata"):
        _schema(dataclasses.make_dataclass("Bad", [("n", int, dataclasses.field(default=1, metadata={"min": 1}))]))


def test_bundled_default_yaml_lists_every_key_at_its_default_and_every_choice():
    assert load_config(DEFAULT_CONFIG) == load_config()
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    for section, keys in SCHEMA.items():
        assert set(data[section]) == set(keys), section
    assert "body" in data
    text = DEFAULT_CONFIG.read_text()
    for section, keys in SCHEMA.items():
        for key, spec in keys.items():
            if spec.kind == "choice":  # the comment on the key's line documents each allowed value
                comment = re.search(rf"^  {key}: \S+ +#(.*)$", text, re.MULTILINE)[1]
                assert all(re.search(rf"\b{c}\b", comment) for c in spec.choices), (section, key)


def test_dump_load_round_trip(tmp_path):
    body = tmp_path / "body.yaml"
    BodyDims().to_yaml(body)
    th = tmp_path / "th.yaml"
    default_thresholds("paper", "whole").to_yaml(th)
    cfg = load_config(
        None,
        {
            "tracker": {"method": "hpso", "n_particles": 4, "scoring": "whole", "predict": "velocity"},
            "fitness.silhouette": "paper",
            "fitness.sampler": "3d",
            "fitness.surface_points": 100,
            "pso.vmax_fraction": 0.25,
            "pso.delta_alpha": 0.03,
            "apso.w1": 1.0,
            "apso.thresholds": str(th),
            "hpso.range_scale": 1.5,
            "observe.correct_exposure": False,
            "observe.shadow_lo": 0.4,
            "body": str(body),
        },
    )
    assert cfg != load_config()
    path = _write(tmp_path, dump_config(cfg), "dumped.yaml")
    again = load_config(path)
    assert again == cfg
    assert again.tracking.fitness.sampler == "3d" and again.apso.thresholds == str(th.resolve())
    assert load_config(_write(tmp_path, dump_config(load_config()), "d2.yaml")) == load_config()


def test_dotted_and_nested_overrides_agree_and_override_the_file(tmp_path):
    path = _write(tmp_path, "tracker: {method: pso, n_particles: 6}\n")
    a = load_config(path, {"tracker.method": "hpso"})
    b = load_config(path, {"tracker": {"method": "hpso"}})
    assert a == b and a.method == "hpso" and a.tracking.n_particles == 6


def test_empty_file_and_empty_sections_give_defaults(tmp_path):
    assert load_config(_write(tmp_path, "")) == RunConfig()
    assert load_config(_write(tmp_path, "tracker:\nfitness: {}\n", "b.yaml")) == RunConfig()


def test_relative_paths_are_relative_to_the_config_file(tmp_path):
    sub = tmp_path / "cfg"
    sub.mkdir()
    BodyDims().to_yaml(sub / "me.yaml")
    cfg = load_config(_write(sub, "body: me.yaml\n"))
    assert cfg.body == str((sub / "me.yaml").resolve())


def test_unknown_key_names_file_key_and_suggestion(tmp_path):
    path = _write(tmp_path, "fitness:\n  silhuette: paper\n")
    with pytest.raises(ConfigError) as e:
        load_config(path)
    msg = str(e.value)
    assert str(path) in msg and "fitness.silhuette" in msg and "did you mean 'fitness.silhouette'" in msg
    assert "valid keys" in msg and "coverage_points" in msg and "\n" not in msg


def test_unknown_section_and_key_in_the_wrong_section(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown section 'trackr' \(did you mean 'tracker'\?\)"):
        load_config(_write(tmp_path, "trackr: {method: apso}\n"))
    with pytest.raises(ConfigError, match=r"'tracker.silhouette' \(it belongs in 'fitness.silhouette'\)"):
        load_config(_write(tmp_path, "tracker: {silhouette: paper}\n", "b.yaml"))


@pytest.mark.parametrize(
    "text, key",
    [
        ("fitness: {silhouette: foo}", "fitness.silhouette"),
        ("tracker: {n_particles: 0}", "tracker.n_particles"),
        ("tracker: {n_particles: 2.5}", "tracker.n_particles"),
        ("tracker: {method: foo}", "tracker.method"),
        ("apso: {w0: 1.5}", "apso.w0"),  # w0 > w1
        ("apso: {w0: 0.05}", "apso.w0"),  # below the stopping inertia
        ("pso: {c1: -1}", "pso.c1"),
        ("hpso: {motion_prior: -0.01}", "hpso.motion_prior"),
        ("hpso: {motion_prior: .inf}", "hpso.motion_prior"),
        ("pso: {delta_alpha: .nan}", "pso.delta_alpha"),
        ("fitness: {surface_points: 5}", "fitness.surface_points"),
        ("observe: {correct_exposure: 3}", "observe.correct_exposure"),
        ("apso: {thresholds: missing.yaml}", "apso.thresholds"),
        ("body: missing.yaml", "body"),
        ("fitness: paper", "fitness"),
    ],
)
def test_bad_values_raise_one_line_naming_file_and_key(tmp_path, text, key):
    path = _write(tmp_path, text + "\n")
    with pytest.raises(ConfigError) as e:
        load_config(path)
    msg = str(e.value)
    assert str(path) in msg and key in msg and "\n" not in msg


def test_bad_choice_names_file_key_and_the_allowed_values(tmp_path):
    path = _write(tmp_path, "tracker:\n  method: apsoo\n")
    with pytest.raises(ConfigError) as e:
        load_config(path)
    assert str(e.value) == f"{path}: tracker.method: must be one of {', '.join(METHODS)}, got 'apsoo'"


@pytest.mark.parametrize(
    "text, key, lines",
    [
        ("tracker:\n  method: hpso\n  method: apso\n", "'method'", (3, 2)),
        ("tracker: {method: hpso}\npso: {c1: 1}\ntracker: {n_particles: 4}\n", "'tracker'", (3, 1)),
    ],
)
def test_duplicate_keys_are_refused(tmp_path, text, key, lines):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_config(path)
    assert str(e.value).startswith(f"{path}: duplicate key {key} at line {lines[0]} (first at line {lines[1]})")


def test_duplicate_key_in_a_named_body_file(tmp_path):
    body = tmp_path / "me.yaml"
    body.write_text("lengths:\n  torso: 500\n  torso: 520\n")
    with pytest.raises(ConfigError, match=rf"body: {re.escape(str(body))}: duplicate key 'torso' at line 3"):
        load_config(_write(tmp_path, "body: me.yaml\n"))


def test_bad_overrides_and_bad_files(tmp_path):
    with pytest.raises(ConfigError, match=r"overrides: tracker.n_particles: must be an integer >= 2"):
        load_config(None, {"tracker.n_particles": 1})
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match=r"not valid YAML \(line"):
        load_config(_write(tmp_path, "tracker: [method: apso\n"))
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_config(_write(tmp_path, "- a\n- b\n", "list.yaml"))


def test_yaml_number_forms(tmp_path):
    cfg = load_config(_write(tmp_path, "pso: {delta_alpha: 1e-2, vmax_fraction: null, c1: 1}\n"))
    assert cfg.pso.delta_alpha == 0.01 and math.isinf(cfg.pso.vmax_fraction) and cfg.pso.c1 == 1.0


def test_tracker_from_config(example_path, tmp_path):
    from apsojax.sequence import load_sequence

    seq = load_sequence(example_path)
    th = tmp_path / "th.yaml"
    default_thresholds("paper", "placed").to_yaml(th)
    cfg = load_config(
        None,
        {
            "tracker.n_particles": 4,
            "fitness.silhouette": "paper",
            "apso.w0": 0.4,
            "apso.thresholds": str(th),
            "hpso.range_scale": 0.5,
        },
    )
    tr = cfg.tracker(seq)
    assert tr.config == cfg.tracking and tr.observe_config == cfg.observe
    np.testing.assert_allclose(np.asarray(tr.params.levels), [0.4, 1.2, 2.0])
    np.testing.assert_allclose(np.asarray(tr.params.tau1), default_thresholds("paper", "placed").tau1, rtol=1e-6)
    assert float(tr.params.range_scale) == 0.5
    hp = cfg.replace({"tracker.method": "hpso"}).tracker(seq)
    assert hp.config.method == "hpso" and np.all(np.isneginf(np.asarray(hp.params.tau0)))


def test_the_initialise_section_reaches_the_self_initialisation(monkeypatch):
    import apsojax.initialise  # noqa: F401

    init = __import__("sys").modules["apsojax.initialise"]
    cfg = load_config(None, {"initialise.window": 0, "initialise.seed": 3})
    ic = cfg.initialise.init_config()
    assert ic.window == 0 and ic.seed == 3 and ic.particles == init.InitConfig().particles  # the rest: defaults
    assert RunConfig().initialise.init_config() == init.InitConfig()
    small = init.InitConfig(particles=12)
    monkeypatch.setattr(init, "DEFAULT_CONFIG", small)  # read when called, not at import
    assert cfg.initialise.init_config().particles == 12
    from apsojax.bodyfit import SEARCHES

    assert SCHEMA["initialise"]["window_search"].choices == SEARCHES  # the Literal spells bodyfit's searches
    with pytest.raises(ConfigError, match=r"initialise\.window_trials: must be an integer >= 1, got 0"):
        load_config(None, {"initialise.window_trials": 0})
