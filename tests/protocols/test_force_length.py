"""P1 force–length protocol (docs/protocols/force_length.md): active DLM = lumped IC, passive parts, the threshold
shift of the total DLM, and the error paths (bad config → exit 2, numerical failure → exit 1
with the rows computed so far kept)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from epcontrol import cli
from epcontrol.muscles import lambda_model
from epcontrol.protocols import force_length as FL

L0 = 0.1
FMAX = 20.0
LC = 0.025


@pytest.fixture(scope="module")
def run_default(tmp_path_factory):
    out = tmp_path_factory.mktemp("fl") / "force_length"
    code = cli.main(["run", "force_length", "--out", str(out), "-q"])
    assert code == 0
    df = pd.read_csv(out / "force_length.csv")
    summary = pd.read_csv(out / "force_length_summary.csv")
    return df, summary, out


def _case(df, case, lam=None):
    d = df[df.case == case]
    if lam is not None:
        d = d[np.isclose(d["lambda"], lam)]
    return d


def test_columns_cases_and_files(run_default):
    df, summary, out = run_default
    assert list(df.columns) == ["lambda", "case", "length", "force"]
    assert set(df.case) == set(FL.CASES)
    assert sorted(set(df["lambda"].round(12))) == [0.08, 0.09, 0.1, 0.11, 0.12]
    for name in ("force_length_passive.png", "force_length_active.png", "force_length_total.png",
                 "force_length_total_all.png"):
        assert (out / name).stat().st_size > 0
    assert list(summary.columns) == FL.SUMMARY_COLUMNS
    assert "status: ok" in (out / "status.txt").read_text()


def test_ic_rows_are_the_formula(run_default):
    df, _, _ = run_default
    d = _case(df, "ic")
    np.testing.assert_allclose(d.length, d["lambda"] + LC * np.log1p(d.force / FMAX), rtol=1e-14)
    np.testing.assert_allclose(d.length, lambda_model.invariant_characteristic_length(d.force, d["lambda"], lc=LC,
                                                                                      fmax=FMAX), rtol=1e-14)


def test_active_dlm_matches_ic(run_default):
    df, summary, _ = run_default
    for lam in (0.08, 0.09, 0.1, 0.11, 0.12):
        ic = _case(df, "ic", lam).set_index("force").length
        act = _case(df, "dlm_active", lam).set_index("force").length
        assert len(act) == len(ic) == 13
        rel = (act - ic.loc[act.index]).abs() / ic.loc[act.index]
        assert rel.max() <= 0.005, (lam, rel.max())
    assert summary.within_tolerance.all()
    assert (summary.max_rel_error_active <= 0.005).all()


def test_passive_parts(run_default):
    df, _, _ = run_default
    curves = {c: _case(df, c, 0.1).set_index("length").force for c in FL.PASSIVE_CASES}
    # computed once: identical rows for every λ
    for c in FL.PASSIVE_CASES:
        for lam in (0.08, 0.12):
            np.testing.assert_array_equal(_case(df, c, lam).force.to_numpy(), curves[c].to_numpy())
    fib, mat, tot = curves["passive_fibre"], curves["passive_matrix"], curves["passive_total"]
    for c in curves.values():
        assert abs(c.loc[L0]) < 1e-6
    L = tot.index.to_numpy()
    tension, compression = L > L0 + 1e-12, L < L0 - 1e-12
    assert tension.any() and compression.any()
    assert (mat[compression] < 0).all() and (mat[tension] > 0).all()
    assert (fib[tension] > 0).all()
    eps = 1e-9
    assert (tot[tension] >= fib[tension] - eps).all() and (tot[tension] >= mat[tension] - eps).all()
    assert (tot[compression] <= fib[compression] + eps).all() and (tot[compression] <= mat[compression] + eps).all()
    # shear adds nothing in a uniaxial state: total ≈ fibre + matrix (not exactly: separate solves)
    np.testing.assert_allclose(tot[tension], (fib + mat)[tension], rtol=0.02)
    # the Blemker fibre is the stiff part in tension
    assert fib.loc[L.max()] > 5 * mat.loc[L.max()]


def test_force_and_length_control_agree(run_default):
    """Where the muscle is inactive (λ = 0.12, F = 0.5 N: length < λ), the force-controlled total
    DLM bar lies on the length-controlled passive_total curve."""
    df, _, _ = run_default
    p = _case(df, "passive_total", 0.12).sort_values("length")
    d = _case(df, "dlm_total", 0.12)
    row = d[d.force == d.force.min()].iloc[0]
    assert row.length < 0.12
    F_passive = np.interp(row.length, p.length, p.force)
    assert F_passive == pytest.approx(row.force, rel=0.03)


def _shifts(summary):
    return dict(zip(summary["lambda"].round(12), summary.threshold_shift_mm))


def test_threshold_shift_as_spec(run_default):
    _, summary, _ = run_default
    s = _shifts(summary)
    assert s[0.08] > 0
    assert s[0.11] < 0 and s[0.12] < 0
    assert abs(s[0.12]) > abs(s[0.11])
    assert abs(s[0.12]) > abs(s[0.08])
    # the part of each curve below the rest length shifts to longer lengths (λ* rises) ...
    below = dict(zip(summary["lambda"].round(12), summary.shift_below_rest_mm))
    assert below[0.08] > 0 and below[0.09] > 0
    # ... and the part above it to shorter ones, more so the further λ exceeds the rest length
    above = dict(zip(summary["lambda"].round(12), summary.shift_above_rest_mm))
    assert above[0.09] < 0 and above[0.1] < 0
    assert above[0.12] < above[0.11] < above[0.1] < 0
    # the recorded figures match the CSV: the threshold shift at the lowest force, and the mean
    df = run_default[0]
    ic = _case(df, "ic", 0.12).set_index("force").length
    tot = _case(df, "dlm_total", 0.12).set_index("force").length.sort_index()
    assert s[0.12] == pytest.approx(1e3 * (tot.iloc[0] - ic.loc[tot.index[0]]), rel=1e-12)
    mean = dict(zip(summary["lambda"].round(12), summary.mean_shift_mm))
    assert mean[0.12] == pytest.approx(1e3 * (tot - ic.loc[tot.index]).mean(), rel=1e-12)


def test_threshold_shift_positive_at_lambda_0_09(run_default):
    """The effective threshold rises for λ below the rest length, even where the sweep later
    crosses it (the mean over the sweep, ``mean_shift_mm``, mixes both regimes)."""
    _, summary, _ = run_default
    assert _shifts(summary)[0.09] > 0


def test_shift_check_says_what_it_checks_in_plain_words():
    """The summary's shift verdict states the expectation itself, naming no document."""
    ok = pd.DataFrame({"lambda": [0.08, 0.09, 0.11, 0.12], "threshold_shift_mm": [0.5, 0.2, -0.1, -0.3]})
    text = FL._shift_check(ok, 0.1)
    assert text.startswith("as expected (> 0 below the rest length, < 0 above it") and "SPEC" not in text
    bad = ok.assign(threshold_shift_mm=[0.5, 0.2, 0.1, -0.3])
    text = FL._shift_check(bad, 0.1)
    assert text.startswith("not as expected") and "0.11 m (+0.1 mm)" in text and "SPEC" not in text


def test_bad_lambda_exits_2(tmp_path, capsys):
    code = cli.main(["run", "force_length", "--out", str(tmp_path / "bad"), "-q", "--set", "lambdas=[-0.1]"])
    assert code == 2
    err = capsys.readouterr().err
    assert "lambdas" in err and "-0.1" in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the torn step overflows before it fails
def test_numerical_failure_keeps_rows(tmp_path, capsys):
    out = tmp_path / "torn"
    code = cli.main(["run", "force_length", "--out", str(out), "-q",
                     "--set", "lambdas=[0.09]", "--set", "forces=[1.0, 2.0, 1e6]",
                     "--set", "lengths=[0.09, 0.1, 0.11]", "--set", "max_cutbacks=1"])
    assert code == 1
    err = capsys.readouterr().err
    assert "step" in err
    df = pd.read_csv(out / "force_length.csv")
    assert list(df.columns) == ["lambda", "case", "length", "force"]
    act = _case(df, "dlm_active")
    assert sorted(act.force) == [1.0, 2.0]
    ic = _case(df, "ic").set_index("force").length
    np.testing.assert_allclose(act.length, ic.loc[act.force].to_numpy(), rtol=1e-3)
    assert len(_case(df, "passive_total")) == 3
    assert "dlm_total" not in set(df.case)
    assert "numerical failure" in (out / "status.txt").read_text()
