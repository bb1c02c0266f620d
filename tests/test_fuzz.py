"""Config fuzzing: every shipped experiment config, mutated at random, must either load (and
then run or fail cleanly) or be refused with exit code 2 and a one-line error naming the
key -- never a traceback, never a hang.

The mutation engine lives here (``mutations``, ``classify``) so that
``scripts/reliability_report.py`` can rerun it and record the counts in RELIABILITY.md.

Mutations of a leaf (a key, or an item of a list, at any depth): drop it, give it another
type (string, boolean, integer, float, list, table), NaN / +inf / −inf, its negative, zero,
a huge integer (2⁶², 10³⁰), a huge or tiny float, an empty string or list, a missing file;
plus an unknown key beside it and the meta keys (protocol, name) garbled.

Cheap paths: a mutation is validated in-process through
:func:`epcontrol.config.config_from_dict` (what ``epcontrol run`` does before anything runs);
a sample of the refused ones goes through ``epcontrol.cli.main`` (exit 2, one line on stderr,
nothing written) and a few through a subprocess; a handful of accepted ones run for real
with small-mesh overrides (exit 0, 1 or 2, never a traceback).
"""

from __future__ import annotations

import copy
import math
import os
import random
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from epcontrol import protocols
from epcontrol.config import config_from_dict, dumps_toml, read_toml, shipped_configs
from epcontrol.errors import InputError

TESTS_DIR = Path(__file__).resolve().parent
MISSING = object()

#: replacement values: (label, value or factory(old) -> new)
TYPE_SWAPS = [
    ("string", "fuzz"), ("bool", True), ("int", 7), ("float", 0.5), ("list", [1.0, 2.0]),
    ("table", {"fuzz": 1}), ("empty_list", []), ("empty_string", ""),
]
SPECIAL = [("nan", math.nan), ("inf", math.inf), ("-inf", -math.inf)]
HUGE = [("huge_int", 2**62), ("giant_int", 10**30), ("beyond_float", 10**400), ("huge_float", 1e300),
        ("tiny_float", 1e-300)]


def _negate(v):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return -1.0
    return -abs(v) if v != 0 else -1


RANGE = [("negative", _negate), ("zero", lambda v: 0 if isinstance(v, int) and not isinstance(v, bool) else 0.0)]


@dataclass
class Mutation:
    config: str  # shipped config name
    path: tuple  # keys / list indices from the root
    kind: str
    value: object = MISSING  # MISSING: the key is dropped
    old: object = MISSING  # the value in the shipped config

    @property
    def key(self) -> str:
        out = ""
        for p in self.path:
            out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
        return out

    @property
    def leaf_name(self) -> str:
        names = [p for p in self.path if isinstance(p, str)]
        return names[-1] if names else ""

    def apply(self, raw: dict) -> dict:
        data = copy.deepcopy(raw)
        node = data
        for p in self.path[:-1]:
            node = node[p]
        last = self.path[-1]
        if self.kind == "unknown_key":
            node[last] = self.value
        elif self.value is MISSING:
            del node[last]
        else:
            node[last] = self.value
        return data


def leaves(data, prefix=()):
    """Paths of every leaf value (scalars and list items) and of every table/list itself."""
    if isinstance(data, dict):
        for k, v in data.items():
            path = prefix + (k,)
            yield path, v
            if isinstance(v, (dict, list)):
                yield from leaves(v, path)
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield prefix + (i,), v
            if isinstance(v, (dict, list)):
                yield from leaves(v, prefix + (i,))


def mutations(name: str, raw: dict) -> list[Mutation]:
    """Every mutation of the config ``name`` (deterministic order)."""
    out = []
    for path, old in leaves(raw):
        if path == ("run",) or path[0] == "run":
            continue
        if not isinstance(path[-1], int):
            out.append(Mutation(name, path, "drop", old=old))
        for label, v in TYPE_SWAPS + SPECIAL + HUGE + RANGE:
            new = v(old) if callable(v) else v
            if isinstance(new, float) and isinstance(old, float) and new == old:
                continue
            out.append(Mutation(name, path, label, new, old))
        if isinstance(old, str) and path[-1] not in ("protocol",):
            out.append(Mutation(name, path, "missing_file", "/nonexistent/fuzz/file.csv", old))
        if isinstance(old, dict):
            out.append(Mutation(name, path + ("fuzz_unknown",), "unknown_key", 1.0))
    out.append(Mutation(name, ("fuzz_unknown",), "unknown_key", 1.0))
    out.append(Mutation(name, ("protocol",), "garbled", "no_such_protocol"))
    out.append(Mutation(name, ("name",), "garbled", "../escape"))
    return out


def shipped() -> dict:
    protocols.load_builtin()
    return {n: Path(str(e)) for n, e in shipped_configs().items()}


@dataclass
class Outcome:
    mutation: Mutation
    state: str  # "rejected" (InputError naming the key) | "accepted" | "bad" (anything else)
    detail: str = ""
    seconds: float = 0.0


def _ancestors(m: Mutation) -> list[str]:
    out, key = [], ""
    for p in m.path[:-1]:
        key += f"[{p}]" if isinstance(p, int) else (f".{p}" if key else str(p))
        out.append(key)
    return out


def _names_key(err: InputError, m: Mutation) -> bool:
    """Does the error name the mutated key: its dotted path or its name, or -- for a check
    across the keys of one table (a dataclass ``__post_init__``) -- that table?"""
    msg = str(err)
    if m.key in msg or (m.leaf_name and m.leaf_name in msg):
        return True
    return getattr(err, "key", None) in _ancestors(m)


def classify(m: Mutation, raw: dict, path: Path) -> Outcome:
    data = m.apply(raw)
    t0 = time.perf_counter()
    try:
        config_from_dict(data, file=str(path), source=path, name=path.stem, base_dir=path.parent)
    except InputError as e:
        msg = str(e)
        dt = time.perf_counter() - t0
        if "\n" in msg or not msg.strip():
            return Outcome(m, "bad", f"multi-line or empty message: {msg!r}", dt)
        if not _names_key(e, m):
            return Outcome(m, "bad", f"error does not name {m.key!r}: {msg}", dt)
        return Outcome(m, "rejected", msg, dt)
    except RecursionError as e:  # pragma: no cover - reported as a failure
        return Outcome(m, "bad", f"RecursionError: {e}", time.perf_counter() - t0)
    except Exception as e:  # noqa: BLE001 -- exactly what the fuzz looks for
        return Outcome(m, "bad", f"{type(e).__name__}: {e}", time.perf_counter() - t0)
    return Outcome(m, "accepted", "", time.perf_counter() - t0)


def run_all(names=None) -> list[Outcome]:
    out = []
    for name, path in shipped().items():
        if names is not None and name not in names:
            continue
        raw = read_toml(path)
        for m in mutations(name, raw):
            out.append(classify(m, raw, path))
    return out


#: ``--set KEY=VALUE`` texts tried on every key (VALUE is parsed as TOML, else taken as a string)
OVERRIDE_VALUES = ["nan", "inf", "-inf", "1e400", "-1", "0", "99999999999999999999", "1" + "0" * 400, '"text"', "[1, 2]",
                   "{a = 1}", "true", "", "[nan]", "1e-300"]


@dataclass
class OverrideOutcome:
    config: str
    text: str
    state: str  # "rejected" | "accepted" | "bad"
    detail: str = ""


def override_cases(name: str, raw: dict) -> list[str]:
    keys = sorted({".".join(p) for p, _ in leaves(raw)
                   if all(isinstance(x, str) for x in p) and p[0] not in ("run", "protocol")})
    keys.append("no_such_key")
    return [f"{k}={v}" for k in keys for v in OVERRIDE_VALUES]


def run_overrides(names=None) -> list[OverrideOutcome]:
    """Every ``--set`` case through :func:`epcontrol.config.load_config` (the CLI's path)."""
    from epcontrol.config import load_config

    out = []
    for name, path in shipped().items():
        if names is not None and name not in names:
            continue
        for text in override_cases(name, read_toml(path)):
            key = text.split("=", 1)[0]
            try:
                load_config(path, (text,))
            except InputError as e:
                msg = str(e)
                ok = "\n" not in msg and (key in msg or key.split(".")[-1] in msg
                                          or any(getattr(e, "key", None) == key.rsplit(".", i)[0]
                                                 for i in range(1, key.count(".") + 1)))
                out.append(OverrideOutcome(name, text, "rejected" if ok else "bad", msg))
            except Exception as e:  # noqa: BLE001
                out.append(OverrideOutcome(name, text, "bad", f"{type(e).__name__}: {e}"))
            else:
                out.append(OverrideOutcome(name, text, "accepted"))
    return out


def sample(items, k, seed=0):
    items = list(items)
    rng = random.Random(seed)
    return items if len(items) <= k else rng.sample(items, k)


# --------------------------------------------------------------------------------------
# real runs of mutated configs (small meshes, short sequences)
# --------------------------------------------------------------------------------------
#: overrides that make each shipped config cheap to run (skipped where a mutation touches them)
CHEAP = {
    "isometric": {"n_steps": 1, "model.n_length": 2, "model.n_width": 1, "model.load_steps": 1},
    "isotonic": {"n_steps": 1, "model.n_length": 2, "model.n_width": 1, "model.load_steps": 1},
    "pair_equilibrium": {"refinements": [1], "ends": ["axial"], "passive": [True], "model.n_length": 2,
                         "model.n_width": 1, "model.load_steps": 1},
    "force_length": {"lambdas": [0.09], "forces": [1.0, 8.0], "lengths": [0.095, 0.105], "n_length": 2,
                     "n_width": 1},
    "unloading": {"lambdas": [0.09], "fractions": [0.5], "n_length": 2, "n_width": 1, "load_steps": 1},
    "stiffness": {"pair.C_values": [0.015], "pair.R_values": [0.005], "pair.passive": [True],
                  "pair.model.n_length": 2, "pair.model.n_width": 1, "pair.step_load": 0.0,
                  "lips.lambda_ratios": [1.0, 0.9], "lips.points": ["upper_lip"]},
    "ep_movement": {"R": [0.0, -0.002], "C": [0.015], "shift": 0.01, "hold": 0.02, "first_hold": 0.0,
                    "load_hold": 0.03, "load_duration": 0.01, "compare_no_delay": False, "hill.enabled": False,
                    "model.n_length": 2, "model.n_width": 1, "model.load_steps": 1, "dynamics.dt": 0.005},
    "rc_script": {"model.n_length": 2, "model.n_width": 1, "model.load_steps": 1, "dynamics.dt": 0.0125},
    "verification": {"uniaxial_mr.stretches": [1.1], "dlm_bar_ic.forces": [5.0], "locking.coarse": 2,
                     "locking.fine": 4},
}
#: not run for real here: the face models are minutes per run (their loading is fuzzed)
NOT_RUN = ("lip_protrusion", "lip_protrusion_badin", "tongue_vowels", "tongue_vcv")  # minutes each, or external data


def _conflicts(a: tuple, b: tuple) -> bool:
    n = min(len(a), len(b))
    return a[:n] == b[:n]


def cheap_data(m: Mutation, raw: dict) -> dict:
    """The mutated config with :data:`CHEAP` applied where the mutation does not touch it."""
    data = copy.deepcopy(raw)
    for dotted, value in CHEAP.get(m.config, {}).items():
        path = tuple(dotted.split("."))
        if _conflicts(path, m.path):
            continue
        node = data
        for p in path[:-1]:
            node = node.setdefault(p, {})
        node[path[-1]] = copy.deepcopy(value)
    return m.apply(data)


def write_mutated(m: Mutation, raw: dict, folder: Path, index: int) -> Path:
    """Write the cheap mutated config beside copies of the shipped data files it may name."""
    folder.mkdir(parents=True, exist_ok=True)
    src = shipped()[m.config].parent
    for f in src.iterdir():
        if f.is_file() and f.suffix != ".toml" and not (folder / f.name).exists():
            (folder / f.name).write_bytes(f.read_bytes())
    data = cheap_data(m, raw)
    path = folder / f"{m.config}_{index}.toml"
    path.write_text(dumps_toml(data), encoding="utf-8")
    return path


@dataclass
class RunResult:
    mutation: Mutation
    code: int | None  # None: timed out
    stderr: str
    seconds: float

    @property
    def ok(self) -> bool:
        """Exit 0, 1 or 2; no traceback; exit 2 with exactly one error line."""
        if self.code not in (0, 1, 2) or "Traceback" in self.stderr:
            return False
        errors = [ln for ln in self.stderr.splitlines() if ln.startswith("epcontrol: error:")]
        return len(errors) == 1 if self.code == 2 else True


def run_mutation(m: Mutation, raw: dict, folder: Path, index: int, timeout: float = 300.0) -> RunResult:
    """``epcontrol run`` the cheap mutated config in a subprocess (a hang shows as code None)."""
    cfg = write_mutated(m, raw, folder, index)
    env = dict(os.environ, MPLBACKEND="Agg")
    t0 = time.perf_counter()
    try:
        r = subprocess.run([sys.executable, "-m", "epcontrol.cli", "run", str(cfg), "--out",
                            str(folder / f"out_{index}"), "-q"], capture_output=True, text=True,
                           timeout=timeout, env=env, cwd=folder)
        code, err = r.returncode, r.stderr
    except subprocess.TimeoutExpired as e:
        code, err = None, (e.stderr or b"").decode(errors="replace") if isinstance(e.stderr, bytes) else (e.stderr or "")
    return RunResult(m, code, err, time.perf_counter() - t0)


# --------------------------------------------------------------------------------------
# tests
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module", autouse=True)
def _data_folders_for_validation(tmp_path_factory):
    """The configs that need external data (Badin face, tongue) are validated here, never run
    (NOT_RUN): without the data beside the checkout, a stand-in folder passes the data-folder
    check (``mesh/`` inside), so that the mutations are judged on their own keys."""
    from epcontrol.data import DATASETS, find_data_dir

    with pytest.MonkeyPatch.context() as mp:
        for name, ds in DATASETS.items():
            d = find_data_dir(name)
            if d is None or not (d / ds.marker).exists():
                stand_in = tmp_path_factory.mktemp(name)
                (stand_in / ds.marker).mkdir()
                mp.setenv(ds.env_var, str(stand_in))
        yield


@pytest.fixture(scope="module")
def outcomes():
    return run_all()


def test_every_mutation_is_rejected_cleanly_or_accepted(outcomes):
    bad = [o for o in outcomes if o.state == "bad"]
    lines = [f"{o.mutation.config}: {o.mutation.key} <- {o.mutation.kind}: {o.detail}" for o in bad[:20]]
    assert not bad, f"{len(bad)} of {len(outcomes)} mutations misbehaved:\n" + "\n".join(lines)
    assert len(outcomes) > 1000
    # validation is cheap: no mutation takes long to judge (a hang would show here)
    assert max(o.seconds for o in outcomes) < 30.0


def test_non_finite_values_are_always_invalid(outcomes):
    for o in outcomes:
        if o.mutation.kind in ("nan", "inf", "-inf"):
            assert o.state == "rejected", (o.mutation.config, o.mutation.key, o.mutation.kind, o.detail)


def test_integers_beyond_the_float_range_are_refused_everywhere(outcomes):
    # TOML integers are unbounded in tomllib: 10**400 must not reach float() unguarded
    picked = [o for o in outcomes if o.mutation.kind == "beyond_float"]
    assert picked and all(o.state == "rejected" for o in picked)


def test_huge_integers_are_refused(outcomes):
    # an integer where a size or count goes: 2**62 cells / steps would never finish (a float
    # field takes 2**62 as a float: whether that is physical is the protocol's range check)
    n = 0
    for o in outcomes:
        m = o.mutation
        if m.kind in ("huge_int", "giant_int", "beyond_float") and isinstance(m.old, int) and not isinstance(m.old, bool):
            assert o.state == "rejected", (m.config, m.key, m.kind)
            n += 1
    assert n > 50


def test_set_overrides_are_validated_like_the_file():
    outs = run_overrides()
    bad = [o for o in outs if o.state == "bad"]
    assert not bad, "\n".join(f"{o.config}: --set {o.text}: {o.detail}" for o in bad[:20])
    assert len(outs) > 1000
    for o in outs:
        value = o.text.split("=", 1)[1]
        if value in ("nan", "inf", "-inf", "1e400", "[nan]") and o.text.split("=")[0] not in ("name", "description"):
            # a string field takes the text literally (--set label=nan); every number field refuses it
            if o.state == "accepted":
                from epcontrol.config import load_config

                cfg = load_config(shipped()[o.config], (o.text,))
                assert _is_string_field(cfg, o.text.split("=")[0]), (o.config, o.text)
        if o.text.startswith("no_such_key="):
            assert o.state == "rejected"


def _is_string_field(cfg, dotted):
    obj = cfg.params
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return isinstance(obj, (str, os.PathLike))


def test_refused_mutations_exit_2_with_one_line_through_the_cli(outcomes, tmp_path, capsys):
    from epcontrol.cli import main

    raws = {n: read_toml(p) for n, p in shipped().items()}
    refused = sample([o for o in outcomes if o.state == "rejected"], 40, seed=1)
    for i, o in enumerate(refused):
        cfg = write_mutated(o.mutation, raws[o.mutation.config], tmp_path / "cfg", i)
        out = tmp_path / f"out_{i}"
        code = main(["run", str(cfg), "--out", str(out), "-q"])
        err = capsys.readouterr().err
        assert code == 2, (o.mutation.config, o.mutation.key, o.mutation.kind, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("epcontrol: error: "), err
        assert not out.exists()  # refused before anything was written


def test_refused_mutations_in_a_subprocess_print_no_traceback(outcomes, tmp_path):
    raws = {n: read_toml(p) for n, p in shipped().items()}
    kinds = ["nan", "giant_int"]
    picked = []
    for kind in kinds:
        cands = [o for o in outcomes if o.state == "rejected" and o.mutation.kind == kind
                 and o.mutation.config in ("isometric", "ep_movement", "force_length")]
        picked.extend(sample(cands, 1, seed=len(picked)))
    for i, o in enumerate(picked):
        r = run_mutation(o.mutation, raws[o.mutation.config], tmp_path, i, timeout=120)
        assert r.code == 2 and r.ok, (o.mutation.key, o.mutation.kind, r.stderr)


def test_a_handful_of_accepted_mutations_run_cleanly(outcomes, tmp_path, capsys):
    # cheap configs (small meshes): exit 0, 1 or 2 and never an exception out of main()
    from epcontrol.cli import main

    raws = {n: read_toml(p) for n, p in shipped().items()}
    cands = [o for o in outcomes if o.state == "accepted" and o.mutation.kind in ("tiny_float", "huge_float", "zero")
             and o.mutation.config in ("isometric", "isotonic", "force_length", "unloading", "pair_equilibrium")]
    for i, o in enumerate(sample(cands, 5, seed=3)):
        cfg = write_mutated(o.mutation, raws[o.mutation.config], tmp_path / "cfg", i)
        code = main(["run", str(cfg), "--out", str(tmp_path / f"out_{i}"), "-q"])
        err = capsys.readouterr().err
        assert code in (0, 1, 2), (o.mutation.key, o.mutation.kind, err)
        if code:
            assert len([ln for ln in err.splitlines() if ln.startswith("epcontrol: error:")]) == 1, err


@pytest.mark.slow
def test_many_accepted_mutations_run_cleanly_in_subprocesses(outcomes, tmp_path):
    raws = {n: read_toml(p) for n, p in shipped().items()}
    cands = [o for o in outcomes if o.state == "accepted" and o.mutation.config not in NOT_RUN]
    results = [run_mutation(o.mutation, raws[o.mutation.config], tmp_path, i, timeout=300)
               for i, o in enumerate(sample(cands, 60, seed=7))]
    bad = [r for r in results if not r.ok]
    assert not bad, "\n".join(f"{r.mutation.config} {r.mutation.key} {r.mutation.kind}: code {r.code}: "
                              f"{r.stderr[-300:]}" for r in bad)


def cli_argument_cases(tmp: Path) -> list[list[str]]:
    """``epcontrol run`` argument lists that must all be refused (exit 2, one line, nothing written)."""
    (tmp / "afile").write_text("x")
    (tmp / "empty.toml").write_text("")
    (tmp / "binary.toml").write_bytes(b"\xff\xfe\x00\x01protocol")
    (tmp / "syntax.toml").write_text('protocol = "isometric"\nstep = [1, \n')
    (tmp / "folder.toml").mkdir(exist_ok=True)
    cheap = ["--set", "n_steps=1"]
    long_name = "n" * 5000
    return [
        ["run", "no_such_config"], ["run", str(tmp / "missing.toml")], ["run", str(tmp / "folder.toml")],
        ["run", str(tmp / "empty.toml")], ["run", str(tmp / "binary.toml")], ["run", str(tmp / "syntax.toml")],
        ["run", long_name], ["run", long_name + ".toml"],
        ["run", "isometric", "--bogus"], ["run", "isometric", "--set"], ["run", "isometric", "--set", "n_steps"],
        ["run", "isometric", "--set", "=1"], ["run", "isometric", "--set", "a..b=1"],
        ["run", "isometric", "--set", "model.=1"], ["run", "isometric", "--set", "model=1"],
        ["run", "isometric", "--set", "n_steps=1", "--set", "n_steps=nan"],
        ["run", "isometric", "--set", "refinements[0]=2"], ["run", "isometric", "--set", "protocol=nope"],
        ["run", "isometric", "--set", "name=../../etc"], ["run", "isometric", "--set", "model.L0=1e400"],
        ["run", "isometric", *cheap, "--out", ""], ["run", "isometric", *cheap, "--out", str(tmp / "afile")],
        ["run", "isometric", *cheap, "--out", str(tmp / "afile" / "sub")],
        ["run", "isometric", *cheap, "--out", str(tmp / long_name)],
        ["run", "isometric", *cheap, "--out", "."], ["run", "isometric", *cheap, "--out", "/"],
        ["run", "isometric", "extra_positional"], ["bogus_command"], [],
    ]


def test_bad_command_lines_exit_2_with_one_line(tmp_path, capsys, monkeypatch):
    from epcontrol.cli import main

    monkeypatch.chdir(tmp_path)
    cases = cli_argument_cases(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    for argv in cases:
        code = main(argv)
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code == 2, (argv[:4], err)
        assert len(lines) == 1 and lines[0].startswith("epcontrol: error: "), (argv[:4], err)
        assert len(lines[0]) < 600
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written anywhere
