"""EP sequences, the EP controller and the Hill baseline controller."""

import math

import numpy as np
import pytest

from epcontrol.controllers import (EPSequence, EquilibriumPointController, HillActivationController, ScriptError,
                                   lambda_to_rc, rc_to_lambda)
from epcontrol.errors import InputError
from epcontrol.models import MuscleLaw, MusclePair

RC_TARGETS = [dict(R=0.0, C=0.015, hold=0.1), dict(R=-0.005, C=0.015, shift=0.1, hold=0.3),
              dict(R=0.003, C=0.02, shift=0.2, hold=0.3)]


def test_rc_conversion_matches_the_spec_example():
    R, C = lambda_to_rc(0.08, 0.09, 0.1)
    assert R == pytest.approx(-0.005) and C == pytest.approx(0.015)
    lam = rc_to_lambda(R, C, 0.1)
    assert lam["agonist"] == pytest.approx(0.08) and lam["antagonist"] == pytest.approx(0.09)


def test_the_conversions_old_home_is_a_deprecated_alias_of_epcontrol_commands():
    from epcontrol import commands, controllers
    from epcontrol.controllers import sequence

    assert controllers.rc_to_lambda is commands.rc_to_lambda and controllers.lambda_to_rc is commands.lambda_to_rc
    for name in ("rc_to_lambda", "lambda_to_rc"):
        with pytest.warns(DeprecationWarning, match=f"epcontrol.commands.{name}"):
            assert getattr(sequence, name) is getattr(commands, name)
    with pytest.raises(AttributeError):
        sequence.no_such_name


def test_sequence_moves_at_constant_rate_and_holds():
    seq = EPSequence(RC_TARGETS, L0=0.1)
    assert seq.duration == pytest.approx(1.0)
    assert seq.at(-1.0) == {"R": 0.0, "C": 0.015}
    assert seq.at(0.1)["R"] == 0.0
    assert seq.at(0.15)["R"] == pytest.approx(-0.0025)
    assert seq.at(0.35)["R"] == pytest.approx(-0.005)
    ts = np.linspace(0.5, 0.7, 21)
    R = np.array([seq.at(t)["R"] for t in ts])
    np.testing.assert_allclose(np.diff(R), np.diff(R)[0])  # constant rate during the shift
    assert seq.at(5.0) == {"R": 0.003, "C": 0.02}
    ctrl = EquilibriumPointController(seq)
    lam = ctrl(0.6)  # λ moves linearly too
    R6, C6 = ctrl.rc(0.6)
    assert lam == pytest.approx(rc_to_lambda(R6, C6, 0.1))


def test_toml_and_csv_scripts_give_the_same_sequence(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text("L0 = 0.1\n" + "".join(
        "[[target]]\n" + "".join(f"{k} = {v}\n" for k, v in t.items()) for t in RC_TARGETS))
    csv = tmp_path / "s.csv"
    csv.write_text("# a script\nshift,hold,R,C\n" + "".join(
        f"{t.get('shift', 0)},{t['hold']},{t['R']},{t['C']}\n" for t in RC_TARGETS))
    a, b = EPSequence.load(toml), EPSequence.load(csv, L0=0.1)
    for t in np.linspace(0, 1.2, 25):
        assert a.at(t) == pytest.approx(b.at(t))
    lam = tmp_path / "l.csv"
    lam.write_text("shift,hold,lambda_agonist,lambda_antagonist\n0,0.1,0.09,0.09\n0.1,0.1,0.08,0.09\n")
    seq = EPSequence.load(lam)
    assert seq.kind == "lambda" and seq.at(0.15) == pytest.approx({"agonist": 0.085, "antagonist": 0.09})
    EquilibriumPointController(seq, muscles=["agonist", "antagonist"])


@pytest.mark.parametrize("row, match", [
    ("0.1,-0.2,-0.005,0.015", "line 4.*hold.*>= 0"),
    ("0.1,0.2,nan,0.015", "line 4.*finite"),
    ("0.1,0.2,abc,0.015", "line 4.*not a number"),
    ("0.1,0.2,-0.09,0.015", "λ = L0"),
])
def test_bad_csv_scripts_name_the_line(tmp_path, row, match):
    f = tmp_path / "bad.csv"
    f.write_text(f"# comment\nshift,hold,R,C\n0,0.1,0,0.015\n{row}\n")
    with pytest.raises(ScriptError, match=match) as e:
        EPSequence.load(f, L0=0.1)
    assert str(f) in str(e.value)


@pytest.mark.parametrize("text, match", [
    ("[[target]]\nlambda = {agonist = 0.09, antagonist = 0.0}\n", r"target\[0\].lambda.antagonist.*> 0"),
    ("[[target]]\nR = 0.0\nC = 0.01\nshift = 0.1\n", "first target"),
    ("[[target]]\nR = 0.0\nC = 0.01\n[[target]]\nx = 0.002\nshift = 0.1\n", "do not mix"),
    ("[[target]]\nR = 0.0\nC = 0.01\nspeed = 2\n", "speed"),
    ("L0 = 0.1\nfoo = 1\n[[target]]\nR = 0.0\nC = 0.01\n", "key 'foo'"),
    ("[[target]]\nR = 0.0\nC = nan\n", "finite"),
    ("[[target]]\nR = 0.0\nC = 0.01\n[[target]]\nR = 0.0\nC = 0.01\nshift = -1.0\n",
     r"target\[1\].shift.*>= 0"),
])
def test_bad_toml_scripts_name_the_key(tmp_path, text, match):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScriptError, match=match):
        EPSequence.load(f)


def test_unknown_muscle_and_missing_file():
    seq = EPSequence([{"lambda": {"agonist": 0.09, "biceps": 0.09}}])
    with pytest.raises(ScriptError, match="unknown muscle.*biceps"):
        EquilibriumPointController(seq, muscles=["agonist", "antagonist"])
    with pytest.raises(ScriptError, match="not found"):
        EPSequence.load("/nonexistent/script.toml")
    with pytest.raises(InputError, match="L0"):
        EquilibriumPointController(EPSequence(RC_TARGETS))


def test_hill_controller_inverse_static_model_reaches_targets_statically():
    pair = MusclePair(kind="hill", passive=True, n_length=4, n_width=1, law=MuscleLaw(sigma_max=2e5))
    positions = EPSequence([dict(x=0.0, hold=0.1), dict(x=-0.004, shift=0.1, hold=0.2)])
    ctrl = HillActivationController.from_model(pair, positions, cocontraction=0.3)
    a0, a1 = ctrl.feedforward
    assert a0["agonist"] == pytest.approx(a0["antagonist"], abs=1e-6)  # symmetric at x = 0
    assert a1["agonist"] > a1["antagonist"]  # the agonist pulls the junction to -x
    assert 0.5 * (a1["agonist"] + a1["antagonist"]) == pytest.approx(0.3)
    # the feedforward alone holds the target in statics
    pair.equilibrate(a1)
    assert pair.displacement() == pytest.approx(-0.004, abs=1e-7)
    # feedback: too far towards +x -> more agonist, less antagonist
    u = ctrl.excitations(1.0, -0.003, 0.0)
    assert u["agonist"] > a1["agonist"] and u["antagonist"] < a1["antagonist"]
    assert all(0.0 <= v <= 1.0 for v in ctrl.excitations(1.0, 1.0, 0.0).values())
    with pytest.raises(InputError):
        HillActivationController(positions, [a0], kp=1.0)
    with pytest.raises(InputError):
        HillActivationController(positions, [a0, a1], kp=math.nan)
