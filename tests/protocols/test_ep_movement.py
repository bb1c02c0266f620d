"""Protocol ep_movement (P6) end to end on a coarse pair."""

import pandas as pd
import pytest

from epcontrol.cli import main
from epcontrol.config import load_config
from epcontrol.protocols import get
from epcontrol.protocols.ep_movement import COLUMNS, overshoot
from epcontrol.results import ResultWriter

SMALL = ["model.n_length=4", "model.n_width=1", "R=[0.0, -0.005]", "C=[0.015, 0.03]", "first_hold=0.02",
         "hold=0.2", "load_hold=0.2", "load_duration=0.08", "dynamics.dt=0.0025"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ep") / "out"
    config = load_config("ep_movement", SMALL)
    writer = ResultWriter(out)
    outcome = get("ep_movement").run(config, writer)
    writer.commit("ok")
    return outcome, out


def test_trajectory_has_the_contract_columns_per_condition(run):
    _, out = run
    df = pd.read_csv(out / "trajectory.csv")
    assert set(COLUMNS[:11]) <= set(df.columns)
    assert set(df.condition) == {"C=15mm", "C=15mm, td=0", "C=30mm", "hill"}
    dlm = df[df.condition != "hill"]
    lam = dlm.lambda_agonist - dlm.lambda_antagonist
    assert (lam / 2 - dlm.R).abs().max() < 1e-12  # R = (λ_ag − λ_ant)/2
    assert (out / "trajectory.png").exists() and (out / "delay.png").exists()


def test_each_hold_ends_on_the_static_equilibrium(run):
    outcome, out = run
    holds = pd.read_csv(out / "holds.csv")
    moved = holds[holds.target > 0]
    assert len(moved) == 4
    assert (moved.error_rel <= 0.02).all(), moved  # |x − x_eq| ≤ 2 % of |ΔR|, Hill baseline included
    assert outcome.ok


def test_larger_c_is_stiffer_under_the_same_load_pulse(run):
    _, out = run
    pulse = pd.read_csv(out / "pulse.csv").set_index("condition")
    assert pulse.loc["C=30mm", "max_deflection"] < pulse.loc["C=15mm", "max_deflection"]
    assert pulse.loc["C=15mm", "max_deflection"] > 1e-5


def test_delay_overshoots_and_no_delay_does_not(run):
    _, out = run
    df = pd.read_csv(out / "trajectory.csv")
    holds = pd.read_csv(out / "holds.csv")
    from epcontrol.protocols.ep_movement import _sequences
    config = load_config("ep_movement", SMALL)
    seq = _sequences(config.params)[0][1]
    x_eq = holds[holds.condition == "C=15mm"].x_eq.tolist()
    assert overshoot(df[df.condition == "C=15mm"], seq, x_eq) > 1e-5
    assert overshoot(df[df.condition == "C=15mm, td=0"], seq, x_eq) < 1e-7


def test_rc_script_config_and_bad_scripts(tmp_path, capsys):
    script = tmp_path / "mine.csv"
    script.write_text("shift,hold,R,C\n0,0.02,0.0,0.01\n0.05,-0.1,-0.002,0.01\n")
    code = main(["run", "rc_script", "--out", str(tmp_path / "o"), "--set", f"script={str(script)!r}".replace("'", '"')])
    err = capsys.readouterr().err
    assert code == 2
    assert "started" not in err  # rejected with the config, before anything runs
    assert "mine.csv:3" in err and "hold" in err and len(err.strip().splitlines()) == 1


def test_rc_script_prints_no_empty_pulse_table_and_names_its_folder(tmp_path, capsys):
    """Without a load pulse there is no pulse table to print; stdout ends with the results folder."""
    script = tmp_path / "short.csv"
    script.write_text("shift,hold,R,C\n0,0.05,0.0,0.01\n0.05,0.25,-0.002,0.01\n")
    out = tmp_path / "o"
    code = main(["run", "rc_script", "--out", str(out), "-q", "--set", f'script="{script}"',
                 *sum((["--set", s] for s in ("model.n_length=4", "model.n_width=1", "dynamics.dt=0.0025")), [])])
    stdout = capsys.readouterr().out
    assert code == 0
    assert "Empty DataFrame" not in stdout and "== pulse ==" not in stdout and "== holds ==" in stdout
    assert stdout.strip().splitlines()[-1] == f"results: {out}"
    assert not (out / "pulse.csv").exists()


def test_a_failed_run_still_writes_the_trajectory(tmp_path, capsys):
    out = tmp_path / "fail"
    code = main(["run", "ep_movement", "--out", str(out), *sum((["--set", s] for s in SMALL), []),
                 "--set", "C=[0.015]", "--set", "compare_no_delay=false", "--set", "load=1e7",
                 "--set", "dynamics.max_cutbacks=1"])
    err = capsys.readouterr().err
    assert code == 1
    assert "step" in err
    df = pd.read_csv(out / "trajectory.csv")
    assert len(df) > 10 and df.displacement.notna().all()
