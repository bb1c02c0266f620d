"""Protocol ``tongue_vowels``: bad input fails in one line, exit 2, no output folder; the shipped
calibration puts the DLM's landmarks on the Hill ones; the regularised fit reproduces it.

The full protocol (three vowels, ~30-40 min on 2 shared cores) is a documented experiment: its
measured results are in the docs/protocols/tongue.md.  On the real data: /a/ by two static
solves from rest against the shipped λ (CI-sized); a short run (/a/, 0.1 s of dynamics, other
seeds, the fit to convergence) that must give the shipped λ again, marked slow.
"""

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest



@pytest.fixture
def _run(run_protocol):
    """``epcontrol run tongue_vowels --set ...`` quietly into the test's folder (``run_protocol``)."""
    return lambda *sets: run_protocol("tongue_vowels", *sets)


def test_missing_data_folder(_run, tmp_path):
    rc, err, out = _run(f"model.data_dir='{tmp_path / 'nowhere'}'")
    assert rc == 2 and len(err) == 1 and "model.data_dir" in err[0] and not out.exists()


@pytest.mark.usefixtures("tongue_dir")
@pytest.mark.parametrize("sets, needle", [
    (("hill_i.GGX=0.1",), "unknown tongue muscle group"),
    (("hill_a.HG=1.5",), "out of its box"),
    (("dlm_start.GGP=2.0",), "out of its box"),
    (("lambda_box=[1.1, 1.5]",), "lambda_box"),
    (("vowels=['o']",), "unknown vowel"),
])
def test_bad_input_is_one_line_exit_2(_run, tmp_path, sets, needle):
    rc, err, out = _run(*sets)
    assert rc == 2 and len(err) == 1 and needle in err[0] and not out.exists()


class LinearTongue:
    """A stand-in for the DLM tongue whose five landmarks move linearly with λ/l0:
    x = X0 + M·(ρ − 1) (m), ρ_g = λ_g/l0_g; the last group is silent (a zero column of M)."""

    def __init__(self, seed=0):
        rng = np.random.default_rng(seed)
        self.names = ["G0", "G1", "G2", "G3", "SILENT"]
        self.muscles = dict.fromkeys(self.names)
        self._l0 = dict(zip(self.names, (0.05, 0.03, 0.04, 0.02, 0.06)))
        self.M = 0.02 * rng.normal(size=(15, 5))  # m per unit of λ/l0
        self.M[:, 1] = self.M[:, 0] + 1e-4 * rng.normal(size=15)  # G0 and G1 nearly interchangeable
        self.M[:, 4] = 0.0
        self.X0 = rng.normal(size=15) * 0.01
        self.body = type("B", (), {})()
        self.body.u = np.zeros((3, 1))
        self.commands = {n: self._l0[n] for n in self.names}
        self.solves = 0

    def l0(self, n):
        return self._l0[n]

    def set_commands(self, cmd):
        self.commands.update(cmd)

    def equilibrate(self, cmd, n_steps=1):
        self.solves += 1
        self.commands.update(cmd)

    def rho(self):
        return np.array([self.commands[n] / self._l0[n] for n in self.names])

    def landmark_positions(self):
        return (self.X0 + self.M @ (self.rho() - 1.0)).reshape(5, 3)


def test_regularised_fit_is_the_ridge_solution_from_any_start():
    """On a linear landmark map with a silent group and two nearly interchangeable ones, the fit
    minimises Φ = |x − x̂|² + w²|ρ − 1|² exactly: ρ − 1 = (MᵀM + w²I)⁻¹ Mᵀ(x̂ − X0), the same from
    two starts; the silent group stays at ρ = 1."""
    from epcontrol.protocols import tongue_vowels as tv

    fields = tv.TongueVowelsParams.__dataclass_fields__  # the defaults; no data folder needed here
    p = SimpleNamespace(lambda_box=fields["lambda_box"].default_factory(),
                        calibration_regularisation=fields["calibration_regularisation"].default,
                        calibration_max_evals=fields["calibration_max_evals"].default)
    w = p.calibration_regularisation
    fits = []
    for start in ((1.1, 0.9, 1.05, 0.95, 1.2), (0.8, 1.3, 0.9, 1.1, 0.7)):
        m = LinearTongue()
        truth = np.array([1.15, 0.9, 1.2, 0.85, 1.0])
        target = (m.X0 + m.M @ (truth - 1.0)).reshape(5, 3)
        lam, err, n = tv.calibrate(m, {g: s * m.l0(g) for g, s in zip(m.names, start)}, target, p=p)
        assert n == m.solves and n < p.calibration_max_evals  # converged before the cap
        fits.append(np.array([lam[g] / m.l0(g) for g in m.names]))
    ridge = 1.0 + np.linalg.solve(m.M.T @ m.M + w * w * np.eye(5), m.M.T @ (target.ravel() - m.X0))
    for rho in fits:
        np.testing.assert_allclose(rho, ridge, rtol=0, atol=1e-6)
    assert abs(fits[0][4] - 1.0) <= 1e-9  # the silent group: the penalty alone, at the rest ratio
    assert err <= 1e-3  # the penalty costs little landmark distance


@pytest.mark.usefixtures("tongue_dir")
def test_shipped_calibration_puts_the_dlm_landmarks_on_the_hill_ones():
    """/a/: the Hill equilibrium for its excitations and the DLM one for the shipped λ
    (tongue_vowel_lambdas.csv), both static solves from rest by the protocol's own steps, put the
    five landmarks within calibration_tol (0.5 mm) of each other, after a move of millimetres."""
    from epcontrol.data import example_file
    from epcontrol.models.tongue import LANDMARKS
    from epcontrol.protocols import tongue_vowels as tv
    from epcontrol.protocols.tongue_vcv import read_calibration

    p = tv.TongueVowelsParams(vowels=["a"], write_vtu=False, progress=False)
    assert p.calibration_tol == 5e-4
    models = tv.build_models(p)
    hill, dlm = models["hill"], models["dlm"]
    target = tv.equilibrium(hill, {n: 0.0 for n in hill.muscles} | p.hill("a"), fallback=True)
    pos = tv.equilibrium(dlm, read_calibration(example_file("tongue_vowel_lambdas.csv"))["a"], fallback=True)
    g = hill.geometry
    rest = g.mesh.points[[g.landmarks[n] for n in LANDMARKS]]
    assert np.linalg.norm(target - rest, axis=1).max() > 3e-3  # /a/ moves the landmarks by millimetres
    assert np.linalg.norm(pos - target, axis=1).max() <= p.calibration_tol


@pytest.mark.usefixtures("tongue_dir")
@pytest.mark.slow
def test_short_run_from_other_seeds_reproduces_the_shipped_calibration(_run, tmp_path):
    """/a/ with 0.1 s of dynamics and four groups' seeds overridden (so the fit starts from another
    point and state than the default run's): the regularised fit, run to convergence, gives the
    shipped λ again within 1e-3 of l0, and the run is within calibration_tol at equilibrium (exit 0)."""
    from epcontrol.data import example_file

    rc, err, out = _run("vowels=['a']", "duration=0.1", "output_dt=0.05", "ramp_time=0.05",
                        "write_vtu=true", "dlm_start.GH=1.17", "dlm_start.GGM=1.0", "dlm_start.TRANS=1.0",
                        "dlm_start.IL=1.0")
    assert rc == 0, err
    summary = pd.read_csv(out / "summary.csv")
    assert summary.equilibrium_distance_m.iloc[0] <= 5e-4 and bool(summary.within_tol.iloc[0])
    cal = pd.read_csv(out / "calibration.csv").set_index("group")
    shipped = pd.read_csv(example_file("tongue_vowel_lambdas.csv"), comment="#")
    shipped = shipped[shipped.vowel == "a"].set_index("group")
    assert sorted(cal.index) == sorted(shipped.index) and len(cal) == 11
    diff = (cal.dlm_lambda - shipped.dlm_lambda.loc[cal.index]).abs() / shipped.l0.loc[cal.index]
    assert diff.max() <= 1e-3, diff.to_dict()
    lm = pd.read_csv(out / "landmarks.csv")
    assert list(lm.columns[:7]) == ["model", "vowel", "time", "node", "dx", "dy", "dz"]
    assert set(lm.model) == {"hill", "dlm"} and set(lm.vowel) == {"a"}
    ct = pd.read_csv(out / "contours.csv")
    assert len(ct) == 2 * 3 * 27
    assert (out / "vowel_contours.png").is_file() and (out / "vtu" / "hill_a.pvd").is_file()
