"""Agonist–antagonist pair (P2–P4): the behaviours the λ model predicts, not one run's numbers."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from epcontrol import cli
from epcontrol.errors import InputError
from epcontrol.models import MusclePair, pair_theory
from epcontrol.muscles import lambda_model

CMD = {"agonist": 0.08, "antagonist": 0.09}


@pytest.fixture(scope="module")
def equilibria():
    out = {}
    for ends in ("axial", "clamped"):
        for passive in (False, True):
            for r in (1, 2):
                if passive and r == 2:
                    continue
                pair = MusclePair(ends=ends, passive=passive, refinement=r)
                pair.equilibrate(CMD)
                out[ends, passive, r] = pair
    return out


def test_theory_is_R():
    x, f = pair_theory(0.08, 0.09)
    assert x == pytest.approx(-0.005, rel=1e-12)
    # C = L0 - (λ_ag + λ_ant)/2 = 0.015 m: both muscles at A = C
    assert f == pytest.approx(20.0 * np.expm1(0.015 / 0.025), rel=1e-12)


def test_axial_matches_theory_at_every_mesh(equilibria):
    x_th, f_th = pair_theory(0.08, 0.09)
    for r in (1, 2):
        pair = equilibria["axial", False, r]
        assert abs(pair.displacement() - x_th) <= 1e-3 * abs(x_th)
        assert pair.force() == pytest.approx(f_th, rel=1e-3)


def test_clamped_close_and_not_diverging(equilibria):
    x_th, _ = pair_theory(0.08, 0.09)
    e1 = abs(equilibria["clamped", False, 1].displacement() - x_th)
    e2 = abs(equilibria["clamped", False, 2].displacement() - x_th)
    assert e1 <= 1e-2 * abs(x_th)
    assert e2 <= e1 * 1.05


def test_passive_tissue_reduces_displacement(equilibria):
    for ends in ("axial", "clamped"):
        assert abs(equilibria[ends, True, 1].displacement()) < abs(equilibria[ends, False, 1].displacement())


def test_force_is_carried_through(equilibria):
    """Static equilibrium: the reactions at the two ends balance."""
    for pair in equilibria.values():
        assert pair.body.reaction("xmin", 0) == pytest.approx(-pair.force(), rel=1e-6)


def test_bad_commands():
    pair = MusclePair(n_length=2, n_width=1)
    with pytest.raises(InputError, match="λ must be"):
        pair.equilibrate({"agonist": 0.0})
    with pytest.raises(InputError, match="unknown muscle"):
        pair.equilibrate({"biceps": 0.08})
    with pytest.raises(InputError, match="λ must be"):
        pair.equilibrate({"agonist": float("nan")})


def _run(tmp_path, name, *extra):
    out = tmp_path / name
    assert cli.main(["run", name, "--out", str(out), "-q", *extra]) == 0
    return out


def test_isometric_protocol(tmp_path):
    out = _run(tmp_path, "isometric")
    df = pd.read_csv(out / "results.csv")
    assert list(df.columns) == ["step", "lambda_agonist", "lambda_antagonist", "displacement", "force"]
    assert list(df.step) == list(range(11))
    x = df.displacement
    assert (x.max() - x.min()) < 0.02 * abs(x.iloc[0])
    assert np.all(np.diff(df.force) > 0)
    # the factor predicted by the IC at the FE lengths (l_ag = L0 + x)
    ic = lambda_model.invariant_characteristic(0.1 + x, df.lambda_agonist, lc=0.025, fmax=20.0)
    assert df.force.iloc[-1] / df.force.iloc[0] == pytest.approx(ic.iloc[-1] / ic.iloc[0], rel=0.02)
    comp = pd.read_csv(out / "comparison.csv")
    assert comp.ic_force_ratio_end_start.iloc[0] == pytest.approx(ic.iloc[-1] / ic.iloc[0], rel=1e-9)
    assert (out / "isometric.png").exists()


def test_isotonic_protocol(tmp_path):
    df = pd.read_csv(_run(tmp_path, "isotonic") / "results.csv")
    x = df.displacement.to_numpy()
    assert np.all(np.diff(x) < 0)  # moves monotonically towards the agonist
    assert 1.8 < x[-1] / x[0] < 2.2
    assert np.allclose(np.diff(x), -0.0005, rtol=0.1)  # about the shift each step
    assert (df.force.max() - df.force.min()) < 0.05 * df.force.iloc[0]


def test_pair_equilibrium_protocol(tmp_path):
    out = _run(tmp_path, "pair_equilibrium", "--set", "refinements=[1]", "--set", "ends=[\"axial\"]")
    df = pd.read_csv(out / "equilibrium.csv")
    assert list(df.columns) == ["ends", "passive", "refinement", "n_elements", "displacement", "force"]
    d = df[~df.passive]
    assert abs(d.displacement.iloc[0] + 0.005) <= 1e-3 * 0.005


@pytest.mark.parametrize("args,needle", [
    (["--set", "lambda_agonist=0"], "lambda_agonist"),
    (["--set", "lambda_antagonist=-0.09"], "lambda_antagonist"),
    (["--set", "ends=\"loose\""], "ends"),
])
def test_bad_input_exit_2(tmp_path, capsys, args, needle):
    assert cli.main(["run", "isometric", "--out", str(tmp_path / "x"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_unknown_protocol_exit_2(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('protocol = "pair_equlibrium"\n')
    assert cli.main(["run", str(cfg), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "pair_equlibrium" in err and "pair_equilibrium" in err


def test_the_law_kind_is_kind_and_model_its_deprecated_old_name():
    import warnings

    from epcontrol.errors import InputError
    from epcontrol.models import FibreBar

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # kind= warns about nothing
        pair = MusclePair(kind="hill", n_length=1, n_width=1)
    assert {m.kind for m in pair.muscles.values()} == {"hill"}
    assert MusclePair(n_length=1, n_width=1).muscles["agonist"].kind == "dlm"  # the default
    with pytest.warns(DeprecationWarning, match=r"MusclePair\(model=...\) is now MusclePair\(kind=...\)"):
        old = MusclePair(model="hill", n_length=1, n_width=1)
    assert old.muscles["agonist"].kind == "hill"
    with pytest.warns(DeprecationWarning, match=r"Muscle\.model is now Muscle\.kind"):
        assert old.muscles["agonist"].model == "hill"
    with pytest.warns(DeprecationWarning, match="FibreBar"):
        assert FibreBar(model="hill", n_length=1, n_width=1).muscles["muscle"].kind == "hill"
    with pytest.raises(InputError, match="give kind= only"):
        MusclePair(kind="dlm", model="hill")
    with pytest.raises(InputError, match="unknown law kind"):
        MusclePair(kind="lambda")
