"""epcontrol.checks.validate: the bounds a dataclass declares in its field metadata, checked once;
one ParameterError line naming the owner, the field, the value and the allowed range."""

import math
from dataclasses import dataclass, field

import pytest

from epcontrol.checks import validate
from epcontrol.errors import InputError, ParameterError
from epcontrol.fem.dynamics import DynamicsOptions
from epcontrol.fem.materials import DLMActive, MooneyRivlin
from epcontrol.fem.newton import NewtonOptions
from epcontrol.models import FaceTissue, MuscleLaw, OOPLaw, PassiveTissue


@dataclass(frozen=True)
class Box:
    side: float = field(default=1.0, metadata={"gt": 0.0, "le": 2.0, "unit": "m"})
    ratio: float | None = field(default=None, metadata={"ge": 0.0, "lt": 1.0})
    tag: str = "free"  # no metadata: not checked
    any_number: float = field(default=0.0, metadata={"finite": True})

    def __post_init__(self):
        validate(self)


def test_fields_within_their_bounds_pass_and_none_is_left_alone():
    Box()
    Box(side=2.0, ratio=0.0, any_number=-1e300)
    Box(tag=3)  # undeclared fields are not this check's business


@pytest.mark.parametrize("kwargs, field_name, allowed", [
    ({"side": 0.0}, "side", "> 0.0 and <= 2.0"),
    ({"side": 2.5}, "side", "> 0.0 and <= 2.0"),
    ({"side": math.nan}, "side", "> 0.0 and <= 2.0"),
    ({"ratio": 1.0}, "ratio", ">= 0.0 and < 1.0"),
    ({"any_number": math.inf}, "any_number", "a finite number"),
])
def test_a_value_out_of_bounds_is_one_line_naming_owner_field_value_range(kwargs, field_name, allowed):
    with pytest.raises(ParameterError) as e:
        Box(**kwargs)
    msg = str(e.value)
    assert "\n" not in msg
    assert f"Box.{field_name}" in msg and repr(next(iter(kwargs.values()))) in msg and allowed in msg


@pytest.mark.parametrize("value", [True, "1.0"])
def test_bools_and_strings_are_not_numbers(value):
    with pytest.raises(ParameterError, match="Box.side must be a number"):
        Box(side=value)


@pytest.mark.parametrize("factory, name", [
    (lambda: NewtonOptions(rtol=0.0), "key 'rtol'"),  # NewtonOptions keeps its ConfigError (report=)
    (lambda: NewtonOptions(krylov_rtol=1.0), "key 'krylov_rtol'"),
    (lambda: NewtonOptions(atol="1e-3"), "key 'atol'"),
    (lambda: DynamicsOptions(beta=-0.1), "DynamicsOptions.beta"),
    (lambda: DynamicsOptions(history_dt=0.0), "DynamicsOptions.history_dt"),
    (lambda: DynamicsOptions(alpha=True), "DynamicsOptions.alpha"),
    (lambda: PassiveTissue(G1=-1.0), "PassiveTissue.G1"),
    (lambda: MuscleLaw(lc=0.0), "MuscleLaw.lc"),
    (lambda: MuscleLaw(td=1.5), "MuscleLaw.td"),
    (lambda: FaceTissue(density=0.0), "FaceTissue.density"),
    (lambda: OOPLaw(mu=-0.01), "OOPLaw.mu"),
    (lambda: MooneyRivlin(K=-1.0), "MooneyRivlin.K"),
    (lambda: DLMActive(l0=0.0), "DLMActive.l0"),
])
def test_the_parameter_sets_declare_their_bounds(factory, name):
    with pytest.raises(InputError) as e:
        factory()
    assert name in str(e.value) and "\n" not in str(e.value)


def test_the_defaults_and_optional_fields_pass():
    NewtonOptions()
    DynamicsOptions(history_dt=None)
    OOPLaw(lc=None)
    PassiveTissue(c10=0.0, matrix=False)
    MuscleLaw(td=1.0)
