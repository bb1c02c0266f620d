"""The parameter sets of the two muscle laws and how the bodies compose them."""

from __future__ import annotations

import dataclasses

import pytest

from epcontrol.errors import InputError, ParameterError
from epcontrol.fem.materials import DLMActive, HillActive
from epcontrol.fem.muscle import Muscle
from epcontrol.models import MuscleLaw, MusclePair, OOPLaw
from epcontrol.models.tongue import TongueLaw
from epcontrol.muscles import DLMParameters, HillParameters, hill, lambda_model, parameter_field


def test_the_lumped_constants_are_the_parameter_defaults():
    d, h = DLMParameters(), HillParameters()
    assert (lambda_model.LC_3D, lambda_model.MU, lambda_model.FV_PARAMETERS) == (d.lc, d.mu, d.fv)
    assert (hill.LOFL, hill.LLIN, hill.P1, hill.P2, hill.TAU_ACT, hill.TAU_DEACT) == (
        h.lofl, h.llin, h.p1, h.p2, h.tau_act, h.tau_deact)
    assert d.mu == 0.01 and (h.tau_act, h.tau_deact) == (0.010, 0.040)


@pytest.mark.parametrize("make, key", [
    (lambda: DLMParameters(mu=-0.01), "DLMParameters.mu"),
    (lambda: DLMParameters(lc=0.0), "DLMParameters.lc"),
    (lambda: DLMParameters(td=2.0), "DLMParameters.td"),
    (lambda: DLMParameters(fv=(1.0, 2.0)), "DLMParameters.fv"),
    (lambda: HillParameters(tau_act=0.0), "HillParameters.tau_act"),
    (lambda: HillParameters(llin=0.9), "HillParameters.llin"),
    (lambda: HillParameters(fv=(1.0,)), "HillParameters.fv"),
    (lambda: MuscleLaw(tau_deact=-1.0), "MuscleLaw.tau_deact"),
])
def test_out_of_range_parameters_are_refused_by_name(make, key):
    with pytest.raises(ParameterError, match=key.replace(".", r"\.")):
        make()


def test_a_stretch_outside_the_choices_is_refused():
    with pytest.raises(InputError, match="stretch"):
        DLMParameters(stretch="half")


def test_the_users_carry_the_parameter_fields_metadata():
    for owner, name in ((MuscleLaw, "mu"), (OOPLaw, "mu"), (TongueLaw, "mu"), (DLMActive, "mu"),
                        (HillActive, "sigma_max"), (Muscle, "tau_act")):
        f = {g.name: g for g in dataclasses.fields(owner)}[name]
        src = f.metadata["source"]
        law = DLMParameters if src.startswith("DLM") else HillParameters
        assert f.metadata["unit"] == {g.name: g for g in dataclasses.fields(law)}[name].metadata["unit"]
        assert f.default == getattr(law(), name)
    oop = {g.name: g for g in dataclasses.fields(OOPLaw)}["sigma_max"]
    assert oop.default == 1.0e5 and oop.metadata["override"]


def test_an_override_needs_its_reason():
    with pytest.raises(TypeError, match="why"):
        parameter_field(DLMParameters, "mu", default=0.0)


def test_muscle_law_composes_both_parameter_sets():
    law = MuscleLaw(sigma_max=1.5e5, mu=0.02, td=0.01, tau_act=0.02, tau_deact=0.05, hill_fv=False)
    assert law.dlm() == DLMParameters(sigma_max=1.5e5, mu=0.02, td=0.01)
    assert law.hill() == HillParameters(sigma_max=1.5e5, fv=None, tau_act=0.02, tau_deact=0.05)
    assert MuscleLaw().dlm() == DLMParameters()


def test_the_pair_muscles_take_the_laws_parameters():
    dlm = MusclePair(law=MuscleLaw(mu=0.02, lc=0.03))
    mat = dlm.muscles["agonist"].region.material
    assert (mat.mu, mat.lc, mat.l0) == (0.02, 0.03, 0.1)
    assert MusclePair().muscles["agonist"].region.material.mu == DLMParameters().mu
    pair = MusclePair(kind="hill", law=MuscleLaw(tau_act=0.02, tau_deact=0.06))
    for m in pair.muscles.values():
        assert (m.tau_act, m.tau_deact) == (0.02, 0.06)
    default = MusclePair(kind="hill").muscles["agonist"]
    assert (default.tau_act, default.tau_deact) == (hill.TAU_ACT, hill.TAU_DEACT)


def test_a_muscle_refuses_a_non_positive_time_constant():
    region = MusclePair().muscles["agonist"].region
    with pytest.raises(InputError, match="tau_deact"):
        Muscle("m", region, "hill", 0.1, tau_deact=0.0)
