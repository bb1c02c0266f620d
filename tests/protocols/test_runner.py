"""The pure-protocol runner: ``compute`` -> tables, ``figures`` on demand, status and verdict
written once by :func:`epcontrol.protocols.execute`; sweep points without figures by default."""

from __future__ import annotations

from dataclasses import dataclass, field

import pandas as pd
import pytest

from epcontrol import protocols
from epcontrol.config import config_from_dict, to_dict
from epcontrol.errors import ConvergenceError
from epcontrol.results import ResultWriter
from epcontrol.sweeps.worker import run_point

CALLS = {"compute": 0, "figures": 0}


@dataclass(frozen=True)
class PureDemoParams:
    x: float = 2.0
    n: int = field(default=3, metadata={"ge": 1})
    fail_at: int = -1  # row index at which compute raises a Newton failure (-1: never)


def compute_demo(config) -> protocols.Result:
    p = config.params
    CALLS["compute"] += 1
    rows = []
    with protocols.keep_partial(lambda: {"rows.csv": pd.DataFrame(rows, columns=["i", "y"])}) as flush:
        for i in range(p.n):
            if i == p.fail_at:
                raise ConvergenceError("demo Newton failure", step=i, time=0.0)
            rows.append({"i": i, "y": p.x * i})
            flush()
    df = pd.DataFrame(rows, columns=["i", "y"])
    total = pd.DataFrame([{"total": float(df.y.sum())}])
    return protocols.Result(tables={"rows.csv": df, "sub/total.csv": total}, ok=p.x > 0,
                            summary=f"total {df.y.sum():g}", shown={"demo total": total})


def figures_demo(tables, config) -> dict:
    from epcontrol.plotting import pyplot

    CALLS["figures"] += 1
    fig, ax = pyplot().subplots()
    ax.plot(tables["rows.csv"].i, tables["rows.csv"].y)
    return {"rows.png": fig}


PURE_DEMO = protocols.Protocol("pure_demo", PureDemoParams, description="runner test demo",
                               compute=compute_demo, figures=figures_demo)


@pytest.fixture(autouse=True)
def demo():
    protocols.register(PURE_DEMO)
    CALLS.update(compute=0, figures=0)
    yield
    protocols.unregister(PURE_DEMO.name)


def demo_config(**params):
    return config_from_dict({"protocol": "pure_demo", "name": "pure", **params}, file="<test>")


def files(folder):
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


def test_execute_writes_tables_figures_status_and_verdict(tmp_path):
    with ResultWriter(tmp_path / "out") as w:
        outcome = protocols.execute(PURE_DEMO, demo_config(x=2.0, n=3), w)
    out = tmp_path / "out"
    assert set(files(out)) == {"rows.csv", "rows.png", "status.txt", "sub/total.csv"}
    assert pd.read_csv(out / "rows.csv").y.tolist() == [0.0, 2.0, 4.0]
    assert pd.read_csv(out / "sub" / "total.csv").total.tolist() == [6.0]
    assert outcome.ok and outcome.summary == "total 6"
    assert list(outcome.tables) == ["demo total"] and outcome.tables["demo total"].total.iloc[0] == 6.0
    status = (out / "status.txt").read_text()
    assert "ok" in status and "total 6" in status
    assert CALLS == {"compute": 1, "figures": 1}


def test_execute_records_a_failed_verdict(tmp_path):
    with ResultWriter(tmp_path / "out") as w:
        outcome = protocols.execute(PURE_DEMO, demo_config(x=-1.0), w)
    assert not outcome.ok
    assert "failed" in (tmp_path / "out" / "status.txt").read_text()


def test_figures_off_never_calls_figures(tmp_path):
    with ResultWriter(tmp_path / "out") as w:
        protocols.execute(PURE_DEMO, demo_config(), w, figures=False)
    assert not any(f.endswith(".png") for f in files(tmp_path / "out"))
    assert CALLS == {"compute": 1, "figures": 0}


def test_partial_tables_are_written_before_the_error_goes_on(tmp_path):
    w = ResultWriter(tmp_path / "out")
    with pytest.raises(ConvergenceError):
        with w:
            protocols.execute(PURE_DEMO, demo_config(n=5, fail_at=2), w)
    where = w.location if getattr(w, "location", None) else tmp_path / "out"
    assert pd.read_csv(where / "rows.csv").i.tolist() == [0, 1]
    assert CALLS["figures"] == 0


def test_protocol_run_is_the_runner_for_a_pure_protocol(tmp_path):
    """The ``run(config, writer)`` entry (the CLI's) of a pure protocol writes tables and figures."""
    with ResultWriter(tmp_path / "out") as w:
        outcome = PURE_DEMO.run(demo_config(), w)
        w.commit("ok")
    assert {"rows.csv", "rows.png", "sub/total.csv"} <= set(files(tmp_path / "out"))
    assert list(outcome.tables) == ["demo total"]


def test_compute_and_run_together_are_refused():
    with pytest.raises(TypeError, match="not both"):
        protocols.Protocol("both", PureDemoParams, lambda c, w: None, compute=compute_demo)


def test_compute_must_return_a_result(tmp_path):
    bad = protocols.Protocol("bad", PureDemoParams, compute=lambda cfg: {"rows.csv": pd.DataFrame()})
    with ResultWriter(tmp_path / "out") as w, pytest.raises(TypeError, match="not a Result"):
        protocols.execute(bad, demo_config(), w)


def _task(cfg, **extra):
    return {"hash": "abc123", "config": to_dict(cfg), "label": "<test point>", **extra}


@pytest.mark.parametrize("figures", [None, False, True])
def test_sweep_point_writes_figures_only_when_asked(figures):
    extra = {} if figures is None else {"figures": figures}
    res = run_point(_task(demo_config(), **extra))
    assert res["state"] == "done", res["error"]
    assert ("rows.png" in res["files"]) is bool(figures)
    assert "rows.csv" in res["files"] and "status.txt" in res["files"]
    assert CALLS["figures"] == (1 if figures else 0)
    assert res["summary"]["main"]["table"] == "demo total"


def test_sweep_point_of_a_builtin_protocol_has_no_figure_by_default():
    """unloading on a coarse bar: a sweep point writes its two tables and no unloading.png."""
    cfg = config_from_dict({"protocol": "unloading", "name": "u", "lambdas": [0.1], "fractions": [0.5],
                            "n_length": 2, "n_width": 1}, file="<test>")
    res = run_point(_task(cfg))
    assert res["state"] == "done", res["error"]
    assert {"unloading.csv", "unloading_comparison.csv"} <= set(res["files"])
    assert not any(name.endswith(".png") for name in res["files"])


def test_former_run_entry_points_warn_and_still_run(tmp_path, monkeypatch):
    """``unloading.run(config, writer)`` (and the other former entries) warn and run the protocol."""
    from epcontrol.protocols import ep_movement, force_length, pair, stiffness, unloading, verification

    for old in (unloading.run, force_length.run, verification.run, stiffness.run, pair.run_pair_equilibrium,
                pair.run_isometric, pair.run_isotonic, ep_movement.run_ep_movement):
        assert callable(old)
    ran = []
    real = protocols.get("unloading")
    monkeypatch.setitem(protocols.REGISTRY, "unloading", protocols.Protocol(
        "unloading", real.config_class, lambda cfg, w: ran.append(cfg) or protocols.RunOutcome(summary="ran")))
    cfg = config_from_dict({"protocol": "unloading", "name": "u"}, file="<test>")
    with ResultWriter(tmp_path / "out") as w, pytest.warns(DeprecationWarning, match="unloading.run"):
        outcome = unloading.run(cfg, w)
    assert ran == [cfg] and outcome.summary == "ran"


def test_a_copy_of_a_pure_protocol_runs_its_own_compute(tmp_path):
    """``dataclasses.replace`` (a changed check, compute, ...) gives a protocol whose runner is its own."""
    import dataclasses

    calls = []

    def other(cfg):
        calls.append(cfg)
        return compute_demo(cfg)

    copy = dataclasses.replace(PURE_DEMO, compute=other)
    with ResultWriter(tmp_path / "out") as w:
        copy.run(demo_config(), w)
        w.commit("ok")
    assert len(calls) == 1 and CALLS["compute"] == 1


def test_flush_writes_the_growing_table_under_the_runner_only(tmp_path, monkeypatch):
    """Under the runner every ``flush()`` writes rows.csv as it stands (a long run's file follows
    it); ``compute`` called directly writes nothing."""
    written = []
    real = ResultWriter.write_csv

    def spy(self, name, df, **kw):
        written.append((name, len(df)))
        return real(self, name, df, **kw)

    monkeypatch.setattr(ResultWriter, "write_csv", spy)
    result = compute_demo(demo_config(n=3))
    assert written == [] and len(result.tables["rows.csv"]) == 3
    with ResultWriter(tmp_path / "out") as w:
        protocols.execute(PURE_DEMO, demo_config(n=3), w, figures=False)
    assert [n for name, n in written if name == "rows.csv"] == [1, 2, 3, 3]
