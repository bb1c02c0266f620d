"""Long runs talk: a tqdm bar on a terminal, one line per stage in a log, nothing with -q."""

import pytest

from epcontrol import progress
from epcontrol.cli import main


@pytest.fixture(autouse=True)
def _reset():
    yield
    progress.configure(quiet=False, label="", tty=None)


def test_log_gets_one_line_per_stage_and_per_noted_item(capsys):
    progress.configure(quiet=False, label="demo", tty=False)
    with progress.stage("cases", total=2, unit="case") as bar:
        bar.update(note="first")
        bar.update(note="second")
    with progress.stage("run", total=0.5, unit="s") as bar:
        for t in (0.1, 0.3, 0.5):
            bar.advance_to(t)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].startswith("[epcontrol] demo: cases 1/2: first (") and "ETA" in lines[0]
    assert lines[1].startswith("[epcontrol] demo: cases 2/2: second (")
    assert lines[2].startswith("[epcontrol] demo: cases: done, 2 case(s) in ")
    assert lines[3].startswith("[epcontrol] demo: run: done, 0.500 s simulated in ")
    assert len(lines) == 4


def test_terminal_gets_a_bar_with_an_eta(capsys):
    progress.configure(quiet=False, label="demo", tty=True)
    with progress.stage("run", total=1.0, unit="s") as bar:
        bar.advance_to(0.5)
        bar.advance_to(1.0)
    err = capsys.readouterr().err
    assert "demo: run" in err and "t = " in err and "<" in err  # tqdm's [elapsed<remaining]


def test_quiet_and_failed_stages_say_nothing(capsys):
    progress.configure(quiet=True, label="demo", tty=False)
    with progress.stage("cases", total=1) as bar:
        bar.update(note="x")
    progress.configure(quiet=False)
    with pytest.raises(RuntimeError):
        with progress.stage("boom", total=1):
            raise RuntimeError
    assert capsys.readouterr().err == ""


def test_cli_run_reports_stages_unless_quiet(tmp_path, capsys):
    cheap = ["--set", "n_steps=2", "--set", "model.n_length=2", "--set", "model.n_width=1"]
    assert main(["run", "isometric", "--out", str(tmp_path / "a"), *cheap]) == 0
    err = capsys.readouterr().err
    assert "isometric: steps: done, 3 step(s)" in err
    assert main(["run", "isometric", "--out", str(tmp_path / "b"), "-q", *cheap]) == 0
    assert capsys.readouterr().err == ""
