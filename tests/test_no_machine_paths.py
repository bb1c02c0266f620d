"""The package names no machine path: data is found through config keys, environment variables
or paths relative to the checkout (epcontrol.data)."""

import re
from pathlib import Path

import pytest

from epcontrol.data import DATASETS, find_data_dir, require_data_dir
from epcontrol.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "epcontrol"
# an absolute POSIX path in a string literal (/work/..., /home/..., /root, /tmp/..., /opt/...) or a
# Windows drive path
ABSOLUTE = re.compile(r"""["'](/(work|home|root|tmp|opt|usr|mnt|data|Users)\b[^"']*|[A-Za-z]:\\[^"']*)["']""")


def test_no_absolute_path_in_the_package_its_tests_benchmarks_and_examples():
    hits = []
    files = [f for d in ("epcontrol", "tests", "benchmarks", "examples", "scripts") for f in (ROOT / d).rglob("*.py")]
    for f in sorted(files):
        if f.name == "test_no_machine_paths.py":
            continue
        text = f.read_text(encoding="utf-8")
        for i, line in enumerate(f.read_text(encoding="utf-8").splitlines(), 1):
            if ABSOLUTE.search(line):
                hits.append(f"{f.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not hits, "absolute paths in the package:\n" + "\n".join(hits)


@pytest.mark.parametrize("name", sorted(DATASETS))
def test_environment_variable_wins_over_the_checkout(name, tmp_path, monkeypatch):
    monkeypatch.setenv(DATASETS[name].env_var, str(tmp_path))
    assert find_data_dir(name) == tmp_path
    assert find_data_dir(name, tmp_path / "given") == tmp_path / "given"


@pytest.mark.parametrize("name", sorted(DATASETS))
def test_missing_folder_is_one_line_naming_key_and_variable(name, tmp_path, monkeypatch):
    monkeypatch.setenv(DATASETS[name].env_var, str(tmp_path / "nope"))
    with pytest.raises(InputError) as e:
        require_data_dir(name)
    msg = str(e.value)
    assert "\n" not in msg and "model.data_dir" in msg and DATASETS[name].env_var in msg
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="not a copy"):
        require_data_dir(name, tmp_path / "empty")


@pytest.mark.parametrize("config, key", [("lip_protrusion_badin", "model.data_dir"),
                                         ("stiffness", "lips.model.data_dir")])
def test_a_config_that_needs_data_says_which_folder_before_any_output(config, key, tmp_path, monkeypatch,
                                                                      capsys):
    """Without the data the run stops with exit 2 and one line naming the folder, the key, the
    variable and where the checkout looked -- and writes nothing."""
    import epcontrol.data
    from epcontrol.cli import main

    monkeypatch.delenv("EPCONTROL_BADIN_DIR", raising=False)
    missing = tmp_path / "shared" / "data" / "badinface"
    monkeypatch.setattr(epcontrol.data, "_checkout_candidates", lambda ds: [missing])
    out = tmp_path / "out"
    extra = ["--set", 'bodies=["lips"]', "--set", 'lips.model.kind="badin"'] if config == "stiffness" else []
    assert main(["run", config, "--out", str(out), "-q", *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"key '{key}'" in err and "'badinface' data folder" in err
    assert "EPCONTROL_BADIN_DIR" in err and str(missing) in err and "epcontrol data fetch badinface" in err
    assert not out.exists()


def test_an_installed_copy_run_from_the_clone_finds_the_data_beside_it(tmp_path, monkeypatch):
    """``../shared/data/<folder>`` relative to the current folder (the clone's root), for an
    installed package whose source is not in the checkout."""
    import epcontrol.data as data

    clone = tmp_path / "clone"
    (tmp_path / "shared" / "data" / "tongue" / "mesh").mkdir(parents=True)
    clone.mkdir()
    monkeypatch.delenv("EPCONTROL_TONGUE_DIR", raising=False)
    monkeypatch.setattr(data, "__file__", str(tmp_path / "site-packages" / "epcontrol" / "data.py"))
    monkeypatch.chdir(clone)
    assert find_data_dir("tongue") == (tmp_path / "shared" / "data" / "tongue").resolve()
    assert require_data_dir("tongue") == (tmp_path / "shared" / "data" / "tongue").resolve()
