"""Experiment-config layer: TOML -> validated frozen dataclasses, overrides, resolved configs."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from epcontrol import config as cfgmod
from epcontrol import protocols
from epcontrol.config import (
    ExperimentConfig,
    apply_override,
    dumps_toml,
    from_dict,
    load_config,
    parse_override,
    to_dict,
    write_resolved,
)
from epcontrol.errors import ConfigError, InputError, ParameterError


# --------------------------------------------------------------------------------------
# A demo protocol, registered at test time (not part of the package)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Material:
    mu: float = field(default=1.0, metadata={"gt": 0, "unit": "Pa", "doc": "shear modulus"})
    kind: Literal["mooney_rivlin", "neo_hookean"] = "mooney_rivlin"


@dataclass(frozen=True)
class UniaxialMR:
    stretches: list[float] = field(default_factory=lambda: [1.0, 1.1], metadata={"gt": 0})
    tolerance: float = field(default=1e-6, metadata={"gt": 0, "lt": 1})


@dataclass(frozen=True)
class Window:
    lo: float = 0.0
    hi: float = 1.0

    def __post_init__(self):
        if self.hi <= self.lo:
            raise ValueError(f"hi ({self.hi}) must exceed lo ({self.lo})")


@dataclass(frozen=True)
class Stiff:
    k: float = 1.0

    def __post_init__(self):
        if self.k > 100:
            raise ParameterError("too stiff", key="k", value=self.k, allowed="<= 100")


@dataclass(frozen=True)
class DemoParams:
    steps: int = field(default=3, metadata={"ge": 1})
    label: str = "demo"
    verbose: bool = False
    gain: float | None = None
    mesh: Path | None = field(default=None, metadata={"exists": True})
    output: Path = Path("out.dat")
    weights: tuple[float, ...] = (1.0,)
    tags: list[str] = field(default_factory=list)
    counts: list[int] = field(default_factory=lambda: [1])
    material: Material = field(default_factory=Material)
    uniaxial_mr: UniaxialMR = field(default_factory=UniaxialMR)
    window: Window = field(default_factory=Window)
    stiff: Stiff = field(default_factory=Stiff)


@dataclass(frozen=True)
class RequiredParams:
    size: float = field(metadata={"gt": 0, "unit": "m"})
    material: Material = field(default_factory=Material)


def _run_nothing(config, writer):
    return protocols.RunOutcome()


DEMO = protocols.Protocol("cfg_demo", DemoParams, _run_nothing, "config-test demo")
REQ = protocols.Protocol("cfg_required", RequiredParams, _run_nothing, "required keys")


@pytest.fixture(autouse=True)
def demo_protocols():
    protocols.register(DEMO)
    protocols.register(REQ)
    yield
    protocols.unregister(DEMO.name)
    protocols.unregister(REQ.name)


def write(tmp_path: Path, text: str, name: str = "exp.toml") -> Path:
    p = tmp_path / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text, encoding="utf-8")
    return p


def load_err(path, overrides=()) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides)
    msg = str(info.value)
    assert "\n" not in msg, msg  # every error is one line
    return info.value


# --------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------
def test_minimal_config_uses_defaults_and_file_stem(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\n', "my_exp.toml")
    c = load_config(p)
    assert isinstance(c, ExperimentConfig)
    assert c.name == "my_exp" and c.protocol == "cfg_demo" and c.description == ""
    assert c.params == DemoParams(output=tmp_path / "out.dat")
    assert c.source == p.resolve() or c.source == Path(str(p)).absolute()
    assert c.overrides == ()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.params.steps = 4  # type: ignore[misc]


def test_full_config(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "bar.msh").write_text("x")
    p = write(tmp_path, """
protocol = "cfg_demo"
name = "full"
description = "all fields"
steps = 7
label = "hello"
verbose = true
gain = 2
mesh = "meshes/bar.msh"
weights = [1, 2.5]
tags = ["a", "b"]
counts = [1, 2, 3]

[material]
mu = 3
kind = "neo_hookean"

[uniaxial_mr]
stretches = [1.0, 1.2, 1.5]

[run]
whatever = "ignored on load"
""")
    c = load_config(p)
    pr = c.params
    assert c.name == "full" and c.description == "all fields"
    assert pr.steps == 7 and pr.label == "hello" and pr.verbose is True
    assert pr.gain == 2.0 and isinstance(pr.gain, float)
    assert pr.mesh == tmp_path / "meshes" / "bar.msh" and pr.mesh.is_absolute()
    assert pr.weights == (1.0, 2.5) and all(isinstance(w, float) for w in pr.weights)
    assert pr.tags == ["a", "b"] and pr.counts == [1, 2, 3]
    assert pr.material == Material(mu=3.0, kind="neo_hookean")
    assert pr.uniaxial_mr.stretches == [1.0, 1.2, 1.5]


def test_unknown_top_level_key(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\nstepz = 3\n')
    e = load_err(p)
    msg = str(e)
    assert msg.startswith(f"{p}: key 'stepz': unknown key")
    assert "allowed:" in msg and "steps" in msg and "material" in msg
    assert e.key == "stepz" and e.file == str(p)


def test_unknown_nested_key(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\n[material]\nnu = 0.3\n')
    msg = str(load_err(p))
    assert "key 'material.nu': unknown key" in msg and "-- allowed: mu, kind" in msg


@pytest.mark.parametrize(
    "line, key, expected",
    [
        ("steps = 1.5", "steps", "expected an integer (got 1.5)"),
        ("steps = true", "steps", "expected an integer (got True)"),
        ('steps = "3"', "steps", "expected an integer (got '3')"),
        ("verbose = 1", "verbose", "expected a boolean"),
        ("label = 3", "label", "expected a string (got 3)"),
        ('gain = "big"', "gain", "expected float | none (got 'big')"),
        ("gain = true", "gain", "got True"),
        ("weights = 1.0", "weights", "expected list of float (got 1.0)"),
        ("material = 3", "material", "expected a table (got 3)"),
        ("mesh = 3", "mesh", "expected path"),
    ],
)
def test_wrong_type(tmp_path, line, key, expected):
    p = write(tmp_path, f'protocol = "cfg_demo"\n{line}\n')
    e = load_err(p)
    assert e.key == key
    assert expected in str(e), str(e)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "+nan"])
def test_nan_and_inf_always_invalid(tmp_path, value):
    # gain has no range metadata at all: non-finite is still refused
    p = write(tmp_path, f'protocol = "cfg_demo"\ngain = {value}\n')
    e = load_err(p)
    assert e.key == "gain" and "finite" in str(e)
    p = write(tmp_path, f'protocol = "cfg_demo"\n[uniaxial_mr]\nstretches = [1.0, {value}]\n')
    assert load_err(p).key == "uniaxial_mr.stretches[1]"


def test_negative_where_gt_zero(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\n[material]\nmu = -2.0\n')
    e = load_err(p)
    assert str(e) == f"{p}: key 'material.mu': value out of range (got -2.0) -- allowed: > 0 [Pa]"
    p = write(tmp_path, 'protocol = "cfg_demo"\n[material]\nmu = 0\n')
    assert load_err(p).key == "material.mu"
    p = write(tmp_path, 'protocol = "cfg_demo"\nsteps = 0\n')
    assert "allowed: >= 1" in str(load_err(p))
    p = write(tmp_path, 'protocol = "cfg_demo"\n[uniaxial_mr]\ntolerance = 1.0\n')
    assert "allowed: > 0 and < 1" in str(load_err(p))


def test_literal_choice(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\n[material]\nkind = "ogden"\n')
    e = load_err(p)
    assert e.key == "material.kind"
    assert "(got 'ogden') -- allowed: 'mooney_rivlin', 'neo_hookean'" in str(e)


def test_list_element_errors(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\n[uniaxial_mr]\nstretches = [1.0, 1.2, -0.5]\n')
    e = load_err(p)
    assert e.key == "uniaxial_mr.stretches[2]"
    assert str(e).startswith(f"{p}: key 'uniaxial_mr.stretches[2]': value out of range (got -0.5)")
    p = write(tmp_path, 'protocol = "cfg_demo"\ntags = ["a", 1]\n')
    assert load_err(p).key == "tags[1]"
    p = write(tmp_path, 'protocol = "cfg_demo"\ncounts = [1, 2.0]\n')
    assert load_err(p).key == "counts[1]"


def test_path_exists_and_relative_to_config_folder(tmp_path, monkeypatch):
    sub = tmp_path / "configs"
    p = write(sub, 'protocol = "cfg_demo"\nmesh = "bar.msh"\n')
    e = load_err(p)
    assert e.key == "mesh" and "does not exist" in str(e) and "bar.msh" in str(e)
    (sub / "bar.msh").write_text("mesh")
    other = tmp_path / "elsewhere"
    other.mkdir()
    monkeypatch.chdir(other)  # resolution does not depend on the current folder
    c = load_config(p)
    assert c.params.mesh == sub / "bar.msh"
    assert c.params.output == sub / "out.dat"  # no "exists" check on this one


def test_missing_required_key(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_required"\n')
    e = load_err(p)
    assert e.key == "size" and "missing required key" in str(e) and "float" in str(e)
    p = write(tmp_path, 'protocol = "cfg_required"\nsize = 0.1\n')
    assert load_config(p).params.size == 0.1


def test_protocol_key(tmp_path):
    e = load_err(write(tmp_path, "steps = 3\n"))
    assert e.key == "protocol" and "missing required key" in str(e)
    e = load_err(write(tmp_path, 'protocol = "nope"\n'))
    assert e.key == "protocol" and "unknown protocol (got 'nope')" in str(e)
    assert "cfg_demo" in str(e) and "cfg_required" in str(e)
    e = load_err(write(tmp_path, "protocol = 3\n"))
    assert e.key == "protocol"


@pytest.mark.parametrize("bad", ['"a/b"', '""', '".."', "3"])
def test_name_must_be_a_folder_name(tmp_path, bad):
    e = load_err(write(tmp_path, f'protocol = "cfg_demo"\nname = {bad}\n'))
    assert e.key == "name"


def test_post_init_errors_are_wrapped(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\n[window]\nlo = 2.0\nhi = 1.0\n')
    e = load_err(p)
    assert isinstance(e, ConfigError)
    assert str(e) == f"{p}: key 'window': hi (1.0) must exceed lo (2.0)"
    p = write(tmp_path, 'protocol = "cfg_demo"\n[stiff]\nk = 500\n')
    e = load_err(p)
    assert e.key == "stiff.k"
    assert str(e) == f"{p}: key 'stiff.k': too stiff (got 500.0) -- allowed: <= 100"


def test_malformed_toml_names_line_and_column(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\nsteps = 3\nlabel = = "x"\n')
    e = load_err(p)
    msg = str(e)
    assert msg.startswith(str(p)) and "invalid TOML" in msg
    assert "line 3" in msg and "column" in msg


def test_missing_file_and_unknown_name(tmp_path):
    e = load_err(tmp_path / "absent.toml")
    assert "not found" in str(e) and "absent.toml" in str(e)
    e = load_err("no_such_shipped_config")
    assert "verification" in str(e)  # lists the shipped configs
    e = load_err(tmp_path)  # a folder
    assert "folder" in str(e)


def test_shipped_config_is_found_by_name():
    assert "verification" in cfgmod.shipped_configs()
    p = cfgmod._resolve_source("verification")
    assert p.is_file() and p.name == "verification.toml"
    assert tomllib.loads(p.read_text())["protocol"] == "verification"


def test_from_dict_directly(tmp_path):
    params = from_dict(Material, {"mu": 2}, file="x.toml", prefix="material")
    assert params == Material(mu=2.0)
    with pytest.raises(ConfigError, match=r"x.toml: key 'material.mu': value out of range"):
        from_dict(Material, {"mu": -1}, file="x.toml", prefix="material")
    with pytest.raises(ConfigError, match="expected a table"):
        from_dict(Material, [1, 2], file="x.toml")


def test_config_errors_are_input_errors(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\nsteps = -1\n')
    with pytest.raises(InputError):
        load_config(p)


# --------------------------------------------------------------------------------------
# --set overrides
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "text, value",
    [
        ("a=2", 2),
        ("a=2.5", 2.5),
        ("a=[1, 2]", [1, 2]),
        ('a="text"', "text"),
        ("a=true", True),
        ("a=hello", "hello"),  # does not parse as TOML -> raw string
        ("a=hello world", "hello world"),
        ("a.b.c = 3", 3),
        ("a=x=y", "x=y"),
        ("a=", ""),
    ],
)
def test_parse_override(text, value):
    key, parsed, _raw = parse_override(text)
    assert key == text.split("=", 1)[0].strip()
    assert parsed == value and type(parsed) is type(value)


def test_parse_override_nan_and_newline():
    _, v, _ = parse_override("a=nan")
    assert isinstance(v, float) and math.isnan(v)
    _, v, _ = parse_override("a=1\nb = 2")  # would define a second key: kept as a string
    assert v == "1\nb = 2"


@pytest.mark.parametrize("bad", ["novalue", "=3", "a..b=1", ".a=1"])
def test_parse_override_errors(bad):
    with pytest.raises(ConfigError) as info:
        parse_override(bad, file="f.toml")
    assert "\n" not in str(info.value)


def test_overrides_applied_and_recorded(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\nsteps = 3\n')
    ovs = ("steps=5", "weights=[1, 2]", 'label="text"', "material.kind=neo_hookean",
           "uniaxial_mr.tolerance=0.01", "name=renamed", "tags=[\"x\"]")
    c = load_config(p, ovs)
    assert c.params.steps == 5
    assert c.params.weights == (1.0, 2.0)
    assert c.params.label == "text"
    assert c.params.material.kind == "neo_hookean"
    assert c.params.uniaxial_mr.tolerance == 0.01  # table absent from the file: still allowed
    assert c.params.tags == ["x"]
    assert c.name == "renamed"
    assert c.overrides == ovs


def test_override_bare_string_and_string_fields(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\n')
    assert load_config(p, ["label=hello there"]).params.label == "hello there"
    # a string field takes the literal text even when it parses as another TOML type
    assert load_config(p, ["label=nan"]).params.label == "nan"
    assert load_config(p, ["label=2024-01-01"]).params.label == "2024-01-01"
    assert load_config(p, ["label=12"]).params.label == "12"


def test_override_nan_is_rejected(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\n')
    e = load_err(p, ["material.mu=nan"])
    assert e.key == "material.mu" and "finite" in str(e) and "--set material.mu" in str(e)
    e = load_err(p, ["steps=many"])
    assert "expected an integer (got 'many')" in str(e)


def test_override_unknown_key(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\n')
    e = load_err(p, ["material.nu=0.3"])
    assert e.key == "material.nu" and "unknown key" in str(e)
    assert "allowed: material.mu, material.kind" in str(e)
    e = load_err(p, ["stepz=1"])
    assert e.key == "stepz" and "steps" in str(e) and "protocol" in str(e)
    e = load_err(p, ["steps.x=1"])  # steps is not a table
    assert e.key == "steps.x" and "not a table" in str(e)
    e = load_err(p, ["name.x=1"])
    assert e.key == "name.x"
    e = load_err(p, ["steps"])
    assert "KEY=VALUE" in str(e)


def test_apply_override_does_not_mutate():
    raw = {"protocol": "cfg_demo", "material": {"mu": 1.0}}
    out = apply_override(raw, "material.mu=2", "f.toml")
    assert out["material"]["mu"] == 2 and raw["material"]["mu"] == 1.0
    out = apply_override(raw, "window.hi=4", "f.toml")
    assert out["window"] == {"hi": 4}
    out = apply_override(raw, "protocol=cfg_required", "f.toml")
    assert out["protocol"] == "cfg_required"
    out = apply_override(out, "size=2", "f.toml")  # now checked against the new schema
    assert out["size"] == 2
    with pytest.raises(ConfigError):
        apply_override(raw, "size=2", "f.toml")


# --------------------------------------------------------------------------------------
# to_dict / dumps_toml / resolved configs
# --------------------------------------------------------------------------------------
def test_to_dict_has_all_fields(tmp_path):
    p = write(tmp_path, 'protocol = "cfg_demo"\n')
    c = load_config(p)
    d = to_dict(c)
    assert d["protocol"] == "cfg_demo" and d["name"] == "exp"
    assert d["steps"] == 3 and d["output"] == str(tmp_path / "out.dat")
    assert d["material"] == {"mu": 1.0, "kind": "mooney_rivlin"}
    assert d["weights"] == [1.0] and d["gain"] is None
    assert to_dict(c.params)["uniaxial_mr"] == {"stretches": [1.0, 1.1], "tolerance": 1e-6}


def test_resolved_round_trip(tmp_path):
    (tmp_path / "bar.msh").write_text("mesh")
    p = write(tmp_path, """
protocol = "cfg_demo"
description = 'quotes " and \\\\ backslash'
mesh = "bar.msh"
gain = 0.1
weights = [0.1, 1e-300, 3]
[material]
mu = 1e-05
""")
    c = load_config(p, ["steps=9", 'label="a b"', "uniaxial_mr.stretches=[1.0, 1.25]"])
    out = tmp_path / "results" / "config.toml"
    write_resolved(c, out)
    data = tomllib.loads(out.read_text())
    assert data["run"]["overrides"] == ["steps=9", 'label="a b"', "uniaxial_mr.stretches=[1.0, 1.25]"]
    assert data["run"]["source"] == str(c.source)
    assert "epcontrol_version" in data["run"] and "timestamp" in data["run"]
    assert "gain" in data and "mesh" in data
    back = load_config(out)  # [run] ignored, absolute paths kept
    assert back.params == c.params
    assert back.name == c.name and back.description == c.description and back.protocol == c.protocol


def test_dumps_toml_layout():
    text = dumps_toml({"a": 1, "t": {"x": [1, 2], "u": {"y": "s"}}, "b": True, "n": None,
                       "weird key": 1.5, "e": {}})
    assert tomllib.loads(text) == {"a": 1, "b": True, "weird key": 1.5,
                                   "t": {"x": [1, 2], "u": {"y": "s"}}, "e": {}}
    nan = tomllib.loads(dumps_toml({"x": float("nan"), "y": float("-inf")}))
    assert math.isnan(nan["x"]) and nan["y"] == -math.inf


_keys = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), min_size=1, max_size=8)
_scalars = (
    st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**63 - 1)
    | st.floats(allow_nan=False)
    | st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=12)
)
_values = st.recursive(
    _scalars | st.lists(_scalars, max_size=4),
    lambda children: st.dictionaries(_keys, children, max_size=4),
    max_leaves=12,
)


@settings(max_examples=150, deadline=None)
@given(st.dictionaries(_keys, _values, max_size=5))
def test_dumps_toml_round_trips(data):
    assert tomllib.loads(dumps_toml(data)) == data


# --------------------------------------------------------------------------------------
# Registry
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Reserved:
    name: str = "x"


@dataclass(frozen=True)
class _Unsupported:
    data: set = field(default_factory=set)


def test_register_checks_schema():
    with pytest.raises(TypeError, match="reserved"):
        protocols.register(protocols.Protocol("bad1", _Reserved, _run_nothing))
    with pytest.raises(TypeError, match="unsupported"):
        protocols.register(protocols.Protocol("bad2", _Unsupported, _run_nothing))
    with pytest.raises(TypeError, match="dataclass"):
        protocols.register(protocols.Protocol("bad3", dict, _run_nothing))
    assert "bad1" not in protocols.REGISTRY and "bad3" not in protocols.REGISTRY


def test_get_unknown_lists_names():
    with pytest.raises(ConfigError) as info:
        protocols.get("nope", file="f.toml")
    msg = str(info.value)
    assert msg.startswith("f.toml: key 'protocol': unknown protocol (got 'nope') -- allowed:")
    assert "cfg_demo" in msg


def test_load_builtin_skips_missing_modules(monkeypatch):
    monkeypatch.setattr(protocols, "BUILTIN_MODULES", ["epcontrol.protocols.does_not_exist"])
    protocols.load_builtin()  # no error
    assert protocols.DEFAULT_JOB[0][0] == "pair_equilibrium"


def test_env_var_names_unknown_module(monkeypatch):
    monkeypatch.setenv(protocols.ENV_VAR, "no_such_module_xyz")
    with pytest.raises(ConfigError, match="protocol module not found"):
        protocols.load_builtin()


# --------------------------------------------------------------------------------------
# Nested parameter sets: a table overrides its field's default; moved keys are errors
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Law:
    mu: float = field(default=0.0, metadata={"ge": 0.0})
    lc: float = field(default=0.025, metadata={"gt": 0.0})


@dataclass(frozen=True)
class _Body:
    law: _Law = field(default_factory=lambda: _Law(lc=0.03))
    MOVED_KEYS = {"mu": "law.mu", "kind": ("law.lc", "a number now")}


@dataclass(frozen=True)
class _Outer:
    model: _Body = field(default_factory=_Body)


def test_a_nested_table_overrides_the_fields_default_not_the_classes():
    assert from_dict(_Outer, {}).model.law == _Law(lc=0.03)
    assert from_dict(_Outer, {"model": {"law": {"mu": 0.1}}}).model.law == _Law(mu=0.1, lc=0.03)
    assert from_dict(_Outer, {"model": {"law": {"lc": 0.02}}}).model.law == _Law(lc=0.02)
    with pytest.raises(ConfigError, match=r"f.toml: key 'model.law.mu': value out of range"):
        from_dict(_Outer, {"model": {"law": {"mu": -1.0}}}, file="f.toml")


def test_a_moved_key_is_one_line_naming_file_old_and_new_key():
    with pytest.raises(ConfigError) as info:
        from_dict(_Outer, {"model": {"mu": 0.1}}, file="f.toml")
    assert str(info.value) == "f.toml: key 'model.mu': model.mu moved to model.law.mu"
    with pytest.raises(ConfigError, match=r"model.kind moved to model.law.lc \(a number now\)"):
        from_dict(_Outer, {"model": {"kind": 1}}, file="f.toml")
    with pytest.raises(ConfigError) as info:  # --set: the same message
        apply_override({"protocol": "x"}, "model.mu=0.1", "f.toml", schema=_Outer)
    assert "model.mu moved to model.law.mu (from --set)" in str(info.value) and "\n" not in str(info.value)
    assert apply_override({"protocol": "x"}, "model.law.mu=0.1", "f.toml", schema=_Outer) == {
        "protocol": "x", "model": {"law": {"mu": 0.1}}}


@pytest.mark.parametrize("config, old, new", [
    ("pair_equilibrium", "model.lc", "model.law.lc"),
    ("isometric", "model.c10", "model.tissue.c10"),
    ("stiffness", "pair.model.sigma_max", "pair.model.law.sigma_max"),
    ("stiffness", "lips.model.bulk_ratio", "lips.model.tissue.bulk_ratio"),
    ("lip_protrusion", "model.density", "model.tissue.density"),
    ("lip_protrusion", "oop.hill_command", "oop.activation_dynamics"),
    ("force_length", "lc", "law.lc"),
    ("force_length", "stretch", "law.stretch"),
    ("unloading", "sigma_max", "law.sigma_max"),
    ("tongue_vowels", "model.bulk_ratio", "model.tissue.bulk_ratio"),
    ("tongue_vcv", "model.bulk_ratio", "model.tissue.bulk_ratio"),
])
def test_the_protocols_old_flat_keys_name_their_new_place(config, old, new):
    e = load_err(config, [f"{old}=1.0"])
    assert e.key == old and f"{old} moved to {new}" in str(e) and "\n" not in str(e)
    raw = {"protocol": config, **_nested(old, 1.0)}
    with pytest.raises(ConfigError) as info:
        cfgmod.config_from_dict(raw, file="old.toml")
    assert str(info.value).startswith(f"old.toml: key '{old}': {old} moved to {new}")


def _nested(key, value):
    out = value
    for part in reversed(key.split(".")):
        out = {part: out}
    return out


def test_the_protocols_nested_parameter_sets_are_the_model_classes():
    from epcontrol.models import MuscleLaw, PassiveTissue
    from epcontrol.models.face import FaceTissue, OOPLaw

    p = load_config("pair_equilibrium", ["model.law.mu=0.01", "model.tissue.G1=400.0"]).params
    assert p.model.law == MuscleLaw(lc=0.025, mu=0.01) and p.model.tissue == PassiveTissue(G1=400.0)
    p = load_config("lip_protrusion", ["oop.activation_dynamics=true"]).params
    assert p.oop == OOPLaw(activation_dynamics=True) and p.model.tissue == FaceTissue()
    assert load_config("lip_protrusion").params.oop == OOPLaw(activation_dynamics=False)
    e = load_err("isometric", ["model.tissue.c10=0.0"])  # PassiveTissue's own check, with the key
    assert e.key == "model.tissue.c10" and "matrix" in str(e)
    e = load_err("ep_movement", ["model.law.td=0.01"])  # the protocol's own td sets it: one key per value
    assert e.key == "model.law.td" and "allowed: td" in str(e)


@pytest.mark.parametrize("config, override, key", [
    ("force_length", 'law.stretch="cubic"', "law.stretch"),
    ("isometric", 'model.law.stretch="cubic"', "model.law.stretch"),
    ("lip_protrusion", 'model.tissue.volumetric="cubic"', "model.tissue.volumetric"),
    ("tongue_vowels", 'model.tissue.volumetric="cubic"', "model.tissue.volumetric"),
    ("unloading", "law.sigma_max=1e300", "law.sigma_max"),
])
def test_an_error_inside_a_nested_parameter_set_names_the_config_key(config, override, key):
    """A nested class's own check (``MuscleLaw.stretch``) is reported under its config key."""
    e = load_err(config, [override])
    assert e.key == key and f"'{key}'" in str(e)
