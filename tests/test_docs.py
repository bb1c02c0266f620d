"""The documentation site's sources: every page in the nav, every abbreviation defined in the
glossary, the run-time table generated from the one CSV."""

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

#: abbreviations a reader outside the field can look up anywhere (formats, units, tools)
COMMON = {"API", "CLI", "CPU", "CSV", "CUDA", "DIR", "FILE", "KEY", "MB", "MPa", "NAME", "OUT", "PATH", "PID",
          "PNG", "SI", "TOML", "UTC", "UTF", "VALUE", "CONFIG", "SWEEP", "ADDRESS", "ANSYS", "VTK", "JASA", "IJNMBE",
          "MKL", "MP4s", "README", "RESULTS", "RELIABILITY", "ENVS", "LANDMARKS", "GROUP", "GROUPS", "COLAMD",
          "SB3", "QF", "GB", "I1", "I2", "I4", "I5", "C10", "C20", "G1", "G2", "L0", "DOFs", "P2", "P3", "P4", "P5",
          "P6", "P7", "P1"}


def pages() -> list[Path]:
    return [p for p in DOCS.rglob("*.md") if "generated" not in p.parts and "scripts" not in p.parts]


def test_every_page_is_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8").split("\nnav:", 1)[1]
    listed = set(re.findall(r"([\w/]+\.md)", nav))
    missing = [str(p.relative_to(DOCS)) for p in pages() if str(p.relative_to(DOCS)) not in listed]
    assert not missing, f"pages missing from mkdocs.yml's nav: {missing}"


def test_every_abbreviation_the_docs_use_is_in_the_glossary():
    glossary = (DOCS / "glossary.md").read_text(encoding="utf-8")
    defined = set(re.findall(r"\b[A-Z][A-Z0-9]+[a-z]?\b", glossary))
    used = {}
    for p in pages():
        for word in re.findall(r"\b[A-Z][A-Z0-9]+[a-z]?\b", p.read_text(encoding="utf-8")):
            used.setdefault(word, p.name)
    undefined = {w: f for w, f in used.items() if w not in defined and w not in COMMON}
    assert not undefined, f"abbreviations used but not defined in docs/glossary.md: {undefined}"


def test_the_hook_puts_the_run_time_table_into_a_page():
    from epcontrol.run_times import markdown_table

    spec = importlib.util.spec_from_file_location("docs_hooks", DOCS / "hooks.py")
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    page = (DOCS / "run_times.md").read_text(encoding="utf-8")
    assert hooks.MARKER in page
    out = hooks.on_page_markdown(page, None, None, None)
    assert hooks.MARKER not in out and markdown_table() in out
    assert hooks.on_page_markdown("no marker", None, None, None) == "no marker"


def _run_gallery(name, capsys):
    import runpy

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.close("all")
    runpy.run_path(str(ROOT / "examples" / "gallery" / name), run_name="__main__")
    assert plt.get_fignums(), f"{name} drew no figure"
    plt.close("all")
    return capsys.readouterr().out


def test_gallery_invariant_characteristic(capsys):
    out = _run_gallery("plot_invariant_characteristic.py", capsys)
    # l = λ* + lc ln(1 + F/Fmax) = 90 mm + 25 mm · ln 1.5 = 100.137 mm
    assert out.strip() == "100.137 mm"


def test_gallery_pair_equilibrium_lies_on_the_lumped_theory(capsys):
    out = _run_gallery("plot_pair_equilibrium.py", capsys)
    err = float(re.search(r"= ([0-9.e+-]+) mm", out).group(1))
    assert err < 0.01  # mm, against R up to 6 mm


def test_gallery_env_rollout_reaches_its_target(capsys):
    out = _run_gallery("plot_env_rollout.py", capsys)
    assert float(re.search(r"final error ([0-9.]+) mm", out).group(1)) < 0.5


def _blocks(page: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", (DOCS / page).read_text(encoding="utf-8"), flags=re.S)


def _run(code: str, folder: Path):
    import os
    import subprocess
    import sys

    (folder / "snippet.py").write_text(code, encoding="utf-8")
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "snippet.py"], cwd=folder, env=env, capture_output=True, text=True,
                          timeout=600)


def test_the_python_tour_runs_and_the_bar_shortens_towards_its_threshold(tmp_path):
    (code,) = _blocks("python.md")
    r = _run(code, tmp_path)
    assert r.returncode == 0, r.stderr
    length = float(r.stdout.strip().splitlines()[-1])
    # λ* = 0.09 m under 5 N of Fmax = 20 N: the lumped IC gives 0.09 + 0.025 ln 1.25 = 0.0956 m;
    # the passive tissue holds the bar a little longer
    assert 0.0955 < length < 0.1
    assert (tmp_path / "bar.vtu").stat().st_size > 0


def test_the_extending_page_body_example_builds_and_contracts(tmp_path):
    body_code = _blocks("extending.md")[0]
    r = _run(body_code + "\ns = Strap(passive=False)\ns.equilibrate({'strap': 0.045})\n"
             "print(s.body.u[s.body.mesh.node_sets['xmax'], 0].mean())\n", tmp_path)
    assert r.returncode == 0, r.stderr
    # a free DLM strap of rest length 0.05 m shortens to about its threshold 0.045 m (the clamped
    # end's cross-section cannot narrow, so the free end's mean shortening is not exactly 5 mm)
    assert -0.0055 < float(r.stdout.strip().splitlines()[-1]) < -0.0045
