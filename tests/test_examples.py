"""The examples run (a few steps each; the full runs are for users)."""

import importlib.util
from pathlib import Path

import pandas as pd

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
