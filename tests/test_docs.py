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
