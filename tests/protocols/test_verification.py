"""The verification protocol: every case passes, references come from formulas,
a broken tangent is caught, and bad input exits with code 2 and a one-line message."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from epcontrol import cli
from epcontrol.fem.materials import MooneyRivlin
from epcontrol.muscles import lambda_model
from epcontrol.protocols import verification as V

FAST = ["--set", "locking.coarse=8", "--set", "locking.fine=16"]


@pytest.fixture(scope="module")
def verification_csv(tmp_path_factory):
    out = tmp_path_factory.mktemp("verif") / "verification"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = cli.main(["run", "verification", "--out", str(out), "-q", *FAST])
    assert code == 0
    (out.parent / "stdout.log").write_text(stdout.getvalue())  # beside the results, for the summary test
    return pd.read_csv(out / "verification.csv"), out


def test_summary_counts_the_rows_it_prints(verification_csv):
    """The summary's numbers add up to the printed table: checked rows + informative rows = all rows."""
    df, out = verification_csv
    text = (out.parent / "stdout.log").read_text()
    table = text.split("== verification ==")[1].strip().split("\n\n")[0].splitlines()
    assert len(table) - 1 == len(df)  # header + one line per row
    checked, informative = int(df.tolerance.notna().sum()), int(df.tolerance.isna().sum())
    assert f"verification: {checked}/{checked} checked rows within tolerance, {informative} informative row(s) " \
           f"without a tolerance (locking_displacement); {len(df)} rows from {len(V.CASES)} cases" in text


def test_every_case_within_tolerance(verification_csv):
    df, out = verification_csv
    assert list(df.columns) == V.COLUMNS
    cases = set(df.case)
    for name in ("uniaxial_mr", "dlm_bar_ic", "patch_test", "objectivity", "objectivity_rotation", "locking",
                 "locking_displacement"):
        assert name in cases
    for law in ("mooney_rivlin", "blemker_fibre", "criscione_shear", "dlm_active", "hill_active"):
        assert f"tangent_fd_{law}" in cases
    checked = df[df.tolerance.notna()]
    assert (checked.rel_error <= checked.tolerance).all(), checked[checked.rel_error > checked.tolerance]
    assert (out / "verification.png").stat().st_size > 0
    assert (out / "config.toml").exists()


def test_references_are_the_formulas(verification_csv):
    df, _ = verification_csv
    d = df[df.case == "dlm_bar_ic"]
    p = V.DLMBarIC()
    ref = lambda_model.invariant_characteristic_length(d.parameter.astype(float), p.threshold, lc=p.lc,
                                                       fmax=p.sigma_max * p.width**2)
    np.testing.assert_allclose(d.reference, ref, rtol=1e-14)
    np.testing.assert_allclose(d.reference, 0.09 + 0.025 * np.log1p(d.parameter.astype(float) / 20.0), rtol=1e-14)
    u = df[df.case == "uniaxial_mr"]
    lam = u.parameter.astype(float).to_numpy()
    I1 = lam**2 + 2 / lam
    np.testing.assert_allclose(u.reference, 2 * (lam - lam**-2) * (2500 + 2 * 1175 * (I1 - 3)), rtol=1e-13)


def test_locking_is_shown(verification_csv):
    """The plain displacement formulation locks: far stiffer than the mean-dilatation value."""
    df, _ = verification_csv
    disp = df[df.case == "locking_displacement"]
    assert (disp.rel_error > 0.3).all()
    assert disp.tolerance.isna().all()


def test_broken_tangent_is_caught(monkeypatch):
    """Drop the second-derivative terms of Mooney–Rivlin: the FD case must fail."""
    orig = MooneyRivlin.coefficients

    def broken(self, inv, state, tangent):
        d1, d2 = orig(self, inv, state, tangent)
        return d1, {k: 0.0 * v for k, v in d2.items()}

    monkeypatch.setattr(MooneyRivlin, "coefficients", broken)
    rows = V.case_tangent_fd(V.TangentFD(), np.random.default_rng(0))
    mr = [r for r in rows if r["case"] == "tangent_fd_mooney_rivlin"]
    assert all(r["rel_error"] > r["tolerance"] for r in mr)


def test_wrong_ic_would_fail():
    """A DLM bar with a different lc no longer matches the reference: the case has teeth."""
    p = dataclasses.replace(V.DLMBarIC(), forces=[10.0])
    body, dlm = V.dlm_bar(dataclasses.replace(p, lc=0.02))
    rows = V.case_dlm_bar_ic(p, None)
    assert rows[0]["rel_error"] <= p.tolerance
    wrong = V.case_dlm_bar_ic(dataclasses.replace(p, lc=0.02), None)[0]["computed"]
    assert abs(wrong - rows[0]["reference"]) / rows[0]["reference"] > 10 * p.tolerance


def _run(args, cwd):
    return subprocess.run([sys.executable, "-m", "epcontrol.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("content,needle", [
    ('protocol = "verification"\n[uniaxial_mr\n', "line 2"),
    ('protocol = "verification"\n[uniaxial_mr]\nstretchez = [1.1]\n', "uniaxial_mr.stretchez"),
    ('protocol = "verification"\n[uniaxial_mr]\nc10 = -2500.0\n', "uniaxial_mr.c10"),
    ('protocol = "verification"\n[locking]\nbulk_ratio = nan\n', "locking.bulk_ratio"),
])
def test_bad_config_exit_2(tmp_path, content, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(content)
    r = _run(["run", str(cfg), "--out", str(tmp_path / "out")], tmp_path)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("epcontrol: error:")]
    assert len(lines) == 1 and needle in lines[0] and "bad.toml" in lines[0]
    assert "Traceback" not in r.stderr


def test_mesh_with_missing_node_exit_2(tmp_path):
    (tmp_path / "m.node").write_text("1 0 0 0\n2 1 0 0\n3 1 1 0\n4 0 1 0\n5 0 0 1\n6 1 0 1\n7 1 1 1\n")
    (tmp_path / "m.elem").write_text("1 2 3 4 5 6 7 8 1 1 1 1 0 1\n")
    r = _run(["mesh", str(tmp_path / "m.node")], tmp_path)
    assert r.returncode == 2
    assert "m.elem" in r.stderr and "8" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
