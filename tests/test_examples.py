"""The examples run (a few steps each; the full runs are for users)."""

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_random_agent_logs_a_dataframe(tmp_path, capsys):
    df = _load("random_agent").main(["--steps", "3", "--out", str(tmp_path / "t.csv")])
    assert len(pd.read_csv(tmp_path / "t.csv")) == len(df) >= 3
    assert capsys.readouterr().out.splitlines()[-1].startswith("3 steps ")  # not counting the reset row


def test_random_agent_on_the_lips(tmp_path):
    df = _load("random_agent").main(["--env", "lips", "--model", "hill", "--steps", "2",
                                     "--out", str(tmp_path / "l.csv")])
    back = pd.read_csv(tmp_path / "l.csv")
    assert len(back) == len(df) >= 2 and "protrusion" in back.columns


def test_pair_controllers_example_plots_both_controllers(tmp_path):
    runs = _load("pair_controllers").main(["--steps", "3", "--out", str(tmp_path / "f.png")])
    assert set(runs) == {"EP (R, C)", "Hill (activations)"}
    assert (tmp_path / "f.png").stat().st_size > 0


@pytest.mark.parametrize("name, written", [("pair_controllers", "pair_controllers.png"),
                                           ("random_agent", "random_agent.csv")])
def test_examples_write_under_results_by_default(tmp_path, monkeypatch, name, written):
    """Run from a checkout's root, an example leaves nothing beside the sources: its output goes
    under results/."""
    monkeypatch.chdir(tmp_path)
    _load(name).main(["--steps", "2"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]
    assert (tmp_path / "results" / written).stat().st_size > 0


def test_plot_reach_has_units_on_both_axes():
    from epcontrol.plotting import plot_reach

    df = pd.DataFrame({"time": [0.0, 0.01, 0.02], "displacement": [0.0, -0.001, -0.002], "target": [-0.002] * 3})
    ax = plot_reach(df)
    assert ax.get_xlabel() == "time (s)" and ax.get_ylabel() == "junction displacement (mm)"
    assert list(ax.lines[0].get_ydata()) == [0.0, -1.0, -2.0]  # plotted in mm
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["junction", "target"]


def test_train_ppo_smoke_writes_curve_policy_and_table(tmp_path):
    """A few hundred env steps of PPO on the native vector env (the full run is an experiment)."""
    pytest.importorskip("stable_baselines3")
    res = _load("train_ppo").main(["--out", str(tmp_path / "ppo"), "--fast", "--timesteps", "200",
                                   "--n-steps", "40", "--batch-size", "20", "--n-epochs", "1", "--num-envs", "2",
                                   "--num-threads", "2", "--eval-targets", "2", "--episode-steps", "10", "--quiet"])
    out = tmp_path / "ppo"
    curve = pd.read_csv(out / "rc" / "learning_curve.csv")
    assert list(curve.columns[:4]) == ["env_steps", "wall_time_s", "return", "final_error_m"]
    assert len(curve) >= 200 // 10 - 2 and curve["env_steps"].is_monotonic_increasing
    for f in ("policy.zip", "vecnormalize.pkl", "learning_curve.png"):
        assert (out / "rc" / f).stat().st_size > 0
    table = pd.read_csv(out / "evaluation.csv")
    assert list(table["controller"]) == ["PPO", "EP static inverse", "random actions"]
    assert table["mean_error_mm"].notna().all() and (table["targets"] == 2).all()
    # a folder this script did not write is refused before anything is written
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="did not write"):
        _load("train_ppo").main(["--out", str(other), "--timesteps", "10"])
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]
