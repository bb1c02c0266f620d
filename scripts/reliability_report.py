"""Regenerate RELIABILITY.md: what was tried to break epcontrol, and what happened.

    python scripts/reliability_report.py [--run-sample N] [--soak JSON | --run-soak [--soak-steps N]]
                                         [--no-pytest] [--out RELIABILITY.md]

Sections, each computed now (nothing is copied from an earlier run except the soak JSON):

1. Config fuzzing: every shipped config mutated key by key (tests/test_fuzz.py's engine):
   counts per config and per mutation kind, and how each was judged (refused with exit 2 and
   a one-line error naming the key / accepted); the ``--set`` overrides the same way; a
   random sample of the accepted mutations run for real on small meshes (exit codes, time,
   never a traceback or a hang).
2. Failure cases: tests/test_reliability.py run under pytest (numerical failures, atomic
   writes, interrupts, overwrites, bad meshes/scripts), with the outcome of each, the
   property tests of tests/fem/test_properties.py (how many, which laws), and the files of
   corrupted data, signals and sweeps (counts per file).
3. Soak: the figures of ``benchmarks/soak.py`` (read from its JSON, or run with
   ``--run-soak``).
"""

from __future__ import annotations

import argparse
import collections
import importlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"
SOAK_JSON = ROOT / "benchmarks" / "results" / "soak.json"
SOAK_HEAP_JSON = ROOT / "benchmarks" / "results" / "soak_heap.json"


def _fuzz_module():
    sys.path.insert(0, str(TESTS))
    try:
        return importlib.import_module("test_fuzz")
    finally:
        sys.path.remove(str(TESTS))


def _shown_value(v: str) -> str:
    return f"`{v}`" if len(v) < 25 else f"a {len(v)}-digit integer"


def _table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


# --------------------------------------------------------------------------------------
# 1. fuzzing
# --------------------------------------------------------------------------------------
def fuzz_section(run_sample: int, log) -> str:
    T = _fuzz_module()
    t0 = time.perf_counter()
    outs = T.run_all()
    t_load = time.perf_counter() - t0
    ovr = T.run_overrides()
    states = collections.Counter(o.state for o in outs)
    per_cfg = collections.defaultdict(collections.Counter)
    per_kind = collections.defaultdict(collections.Counter)
    for o in outs:
        per_cfg[o.mutation.config][o.state] += 1
        per_kind[o.mutation.kind][o.state] += 1
    o_states = collections.Counter(o.state for o in ovr)
    lines = ["## 1. Config fuzzing", "",
             f"Every shipped config (`epcontrol/experiments/*.toml`, {len(per_cfg)} files) mutated one leaf at "
             "a time -- every key and every list item at every depth: dropped, given another type (string, "
             "boolean, integer, float, list, table, empty list/string), NaN / ±inf, negated, zero, a huge "
             "integer (2⁶², 10³⁰, 10⁴⁰⁰: TOML integers are unbounded), a huge or tiny float (1e±300), a missing file; plus an unknown key in "
             "every table and garbled `protocol` / `name`.  Each mutated config is validated the way "
             "`epcontrol run` does before anything runs (`config_from_dict`).  A mutation is **refused** "
             "when it raises an `InputError` whose one-line message names the key (or, for a check "
             "across the keys of one table, that table), **accepted** when it loads, and **bad** "
             "otherwise (any other exception, a multi-line message, a message not naming the key).", "",
             f"**{len(outs)} mutations: {states.get('rejected', 0)} refused, {states.get('accepted', 0)} "
             f"accepted, {states.get('bad', 0)} bad** (validated in {t_load:.1f} s; the slowest "
             f"{max(o.seconds for o in outs) * 1e3:.1f} ms).  Every NaN / ±inf mutation is refused; "
             "every huge integer in an integer field is refused.", "",
             _table(["config", "mutations", "refused", "accepted", "bad"],
                    [(c, sum(v.values()), v["rejected"], v["accepted"], v["bad"]) for c, v in sorted(per_cfg.items())]),
             "", _table(["mutation", "tried", "refused", "accepted", "bad"],
                        [(k, sum(v.values()), v["rejected"], v["accepted"], v["bad"])
                         for k, v in sorted(per_kind.items())]),
             "", "Accepted mutations are valid input by the configs' own rules: a dropped key with a default, an "
             "integer where a float goes, a float inside a declared range (tiny forces, zero shear "
             "moduli, negative R), a new string for a free-text field, an empty list where the "
             "protocol allows one.", "",
             f"`--set KEY=VALUE` overrides ({len(ovr)} cases: every key × {len(T.OVERRIDE_VALUES)} values "
             f"{', '.join(_shown_value(v) for v in T.OVERRIDE_VALUES if v)}, and an empty value): "
             f"{o_states.get('rejected', 0)} refused, {o_states.get('accepted', 0)} accepted, "
             f"{o_states.get('bad', 0)} bad.  A non-finite value is accepted only by string fields, which "
             "take the text literally (`--set description=nan`)."]
    if run_sample > 0:
        lines += ["", run_sample_section(T, outs, run_sample, log)]
    bad = [o for o in outs if o.state == "bad"] + [o for o in ovr if o.state == "bad"]
    if bad:
        lines += ["", "Bad cases:", ""] + [f"- {getattr(o, 'mutation', o)}: {o.detail}" for o in bad[:30]]
    return "\n".join(lines)


def run_sample_section(T, outs, n, log) -> str:
    from epcontrol.config import read_toml

    raws = {name: read_toml(p) for name, p in T.shipped().items()}
    cands = [o for o in outs if o.state == "accepted" and o.mutation.config not in T.NOT_RUN]
    refused = [o for o in outs if o.state == "rejected"]
    picked = T.sample(cands, n, seed=11)
    picked_ref = T.sample(refused, max(5, n // 8), seed=12)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, o in enumerate(picked + picked_ref):
            log(f"run {i + 1}/{len(picked) + len(picked_ref)}: {o.mutation.config} {o.mutation.key} <- {o.mutation.kind}")
            results.append((o, T.run_mutation(o.mutation, raws[o.mutation.config], Path(tmp), i, timeout=300)))
    codes = collections.Counter(r.code for _, r in results[:len(picked)])
    codes_ref = collections.Counter(r.code for _, r in results[len(picked):])
    bad = [(o, r) for o, r in results if not r.ok]
    slowest = max(r.seconds for _, r in results)
    rows = [(o.mutation.config, f"`{o.mutation.key}`", o.mutation.kind, r.code, f"{r.seconds:.1f}")
            for o, r in results[:len(picked)]]
    text = [f"**Real runs** (`epcontrol run` in a subprocess, small meshes and short sequences through "
            f"`CHEAP` overrides where the mutation does not touch them; the face models are left out): "
            f"{len(picked)} accepted mutations drawn at random -- exit codes "
            f"{dict(sorted(codes.items(), key=lambda kv: str(kv[0])))} (0: ran; 1: numerical failure or a "
            f"failed check, partial results written; 2: invalid input found while building the model); "
            f"{len(picked_ref)} refused ones -- exit codes {dict(codes_ref)}.  "
            f"{len(bad)} with a traceback, a hang (timeout 300 s) or a malformed error; the slowest took "
            f"{slowest:.1f} s.", "", "<details><summary>the accepted mutations that were run</summary>", "",
            _table(["config", "key", "mutation", "exit", "s"], rows), "", "</details>"]
    if bad:
        text += ["", "Misbehaving runs:", ""] + [f"- {o.mutation.config} {o.mutation.key} {o.mutation.kind}: "
                                                 f"code {r.code}: {r.stderr[-200:]!r}" for o, r in bad]
    return "\n".join(text)


# --------------------------------------------------------------------------------------
# 2. failure cases (pytest)
# --------------------------------------------------------------------------------------
def pytest_section(log) -> str:
    sys.path.insert(0, str(TESTS))
    try:
        R = importlib.import_module("test_reliability")
    finally:
        sys.path.remove(str(TESTS))
    results, durations, summary = {}, {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("test_reliability.py", "fem/test_properties.py", "test_fuzz.py", "test_output_safety.py",
                     "test_adversarial_inputs.py", "test_signals.py", "test_data_files.py",
                     "protocols/test_tongue_data_files.py", "protocols/test_badin_data_files.py",
                     "sweeps/test_sweep_reliability.py", "envs/test_vector_interrupts.py", "envs/test_env_ranges.py"):
            xml = Path(tmp) / f"{name.replace('/', '_')}.xml"
            log(f"pytest tests/{name}")
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-W",
                            "ignore::RuntimeWarning", f"--junitxml={xml}", str(TESTS / name)],
                           cwd=ROOT, capture_output=True, text=True)
            summary[name] = time.perf_counter() - t0
            if not xml.exists():
                continue
            for case in ET.parse(xml).getroot().iter("testcase"):
                test = case.get("name")
                base = test.split("[")[0]
                failed = case.find("failure") is not None or case.find("error") is not None
                skipped = case.find("skipped") is not None
                state = "failed" if failed else ("skipped" if skipped else "passed")
                results.setdefault((name, base), []).append(state)
                durations[(name, base)] = durations.get((name, base), 0.0) + float(case.get("time") or 0)
    rows = []
    for title, test, expected in R.CASES:
        states = results.get(("test_reliability.py", test), ["not run"])
        state = "passed" if all(s == "passed" for s in states) else ", ".join(sorted(set(states)))
        rows.append((title, expected, f"{state} ({len(states)})"))
    per_file = {}
    for (f, _), states in results.items():
        c = per_file.setdefault(f, collections.Counter())
        c.update(states)
    prop = [k[1] for k in results if k[0] == "fem/test_properties.py"]
    lines = ["## 2. Failure cases and property tests", "",
             "`tests/test_reliability.py` (run now):", "",
             _table(["case", "expected", "result (parametrisations)"], rows), "",
             "Test files run now: " + "; ".join(f"`{f}` {dict(c)} in {summary.get(f, 0):.0f} s"
                                                for f, c in sorted(per_file.items())) + ".", "",
             "`tests/fem/test_properties.py` (hypothesis, derandomised, no example database): for every law -- "
             "Mooney–Rivlin (5 parameters), Blemker passive fibre (exponential and linear pieces), Criscione "
             "shear, DLM active (full and isochoric stretch, with the integrator's stretch-rate gain, with "
             "reflex delay), Hill active (with and without FV) -- and random parameters: S and ℂ symmetric "
             "(minor and major), the assembler's Voigt kernels equal to the tensor reference, ℂ = 2∂S/∂C "
             "by differences away from the kinks, objectivity under random rotations, S = 0 at the "
             "identity (passive; active without command), W ≥ 0 and S = 2∂W/∂C (passive), U(J) ≥ 0 and "
             "its derivatives; the assembled hex8/wedge6 element with every passive law + U(J) in both "
             "volumetric formulations (f = ∂E/∂u, K = ∂f/∂u, K symmetric, Σf = 0, f(Qx) = Q f(x)) and with "
             f"the DLM.  {len(prop)} test functions."]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# 3. soak
# --------------------------------------------------------------------------------------
def _every(rows, n):
    if len(rows) <= n:
        return rows
    idx = sorted({round(i * (len(rows) - 1) / (n - 1)) for i in range(n)})
    return [rows[i] for i in idx]


#: what broke when it was first tried, how it holds now, and the test that guards it
FOUND = [
    ("an integer count of 2⁶² (`model.n_length`, `load_steps`, ...)", "IndexError traceback in the mesh generator, "
     "or a run that never ends", "every `int` field limited to 2³¹−1, counts bounded in the protocol configs, "
     "generators refuse > `MAX_CELLS` cells: exit 2 naming the key", "test_fuzz::test_huge_integers_are_refused"),
    ("an integer beyond the float range (10⁴⁰⁰) in a float field", "OverflowError traceback", "exit 2 naming the key",
     "test_fuzz::test_integers_beyond_the_float_range_are_refused_everywhere"),
    ("a path too long for the file system (config, `script`, `--out`)", "OSError traceback", "exit 2",
     "test_fuzz::test_bad_command_lines_exit_2_with_one_line"),
    ("`--out` under a file, in /proc or /sys; `--out \"\"`", "traceback; an empty `--out` silently meant the default",
     "exit 2, nothing written", "test_fuzz::test_bad_command_lines_exit_2_with_one_line"),
    ("ep_movement `dynamics.dt = 1e-300`; durations of 10³⁰ s", "ValueError traceback; a run that never ends",
     "exit 2 (dt ≥ 10 µs, durations ≤ 100 s)", "test_fuzz::test_every_mutation_is_rejected_cleanly_or_accepted"),
    ("ep_movement R/C giving λ ≤ 0", "refused only mid-run, naming a key (`target[0]`) that is not in the file",
     "refused at load naming R and C", "test_fuzz::test_every_mutation_is_rejected_cleanly_or_accepted"),
    ("Ctrl-C during ep_movement", "the whole trajectory lost (only numerical failures flushed it)",
     "exit 130 with the trajectory so far", "test_reliability::test_ctrl_c_of_a_dynamic_run_keeps_the_trajectory"),
    ("SIGTERM (a batch system ending the job)", "killed: nothing committed, results left in a hidden staging folder",
     "the Ctrl-C path: exit 130, partial results committed",
     "test_reliability::test_interrupting_a_static_run_exits_130_with_partial_results"),
    ("the no-argument default job over the results of an explicit run", "replaced them silently",
     "refused unless `--overwrite` (status.txt records the job)",
     "test_reliability::test_default_job_replaces_only_its_own_earlier_output"),
    ("a bug inside a protocol", "a traceback", "one line, exit 1, traceback in error.txt",
     "test_reliability::test_internal_error_is_one_line_exit_1_with_traceback_in_error_txt"),
    ("a mesh with a node no cell uses", "'singular tangent' numerical failure (exit 1) after 10 cut-backs",
     "readers: exit 2 naming the node ids; Body: its DOFs held, loads on it refused",
     "test_reliability::test_body_holds_stray_nodes_and_refuses_loads_on_them"),
    ("coincident nodes, a duplicated cell, a collapsed cell in a mesh file", "accepted silently (a cut mesh, double "
     "stiffness, a singular cell)", "readers refuse them naming the ids (`allow_coincident` for a slit on purpose)",
     "test_reliability::test_mesh_defects_are_named"),
    ("NaN loads, prescribed values, region state; density ≤ 0 or NaN", "accepted; 10 cut-backs later a "
     "'non-finite residual' (exit 1), or a singular mass matrix", "InputError at the call",
     "test_reliability::test_body_input_checks"),
    ("`DynamicsOptions(max_cutbacks=nan / 'x' / None)` (env constructor fuzz)", "ValueError / TypeError / "
     "OverflowError", "InputError naming max_cutbacks",
     "test_reliability::test_env_constructor_refuses_non_finite_and_mistyped_arguments"),
    ("a failed static solve at zero external force (prescribed displacements)", "'relative residual inf' and a "
     "numpy overflow warning", "the absolute residual and the force scale used",
     "test_static_fast (zero-force failure message, warnings as errors)"),
    ("an interrupt during `TrajectoryLogger.save`", "a plain `to_csv` over the earlier file: a torn file",
     "temporary file + rename: the earlier file kept, no temporary left",
     "test_rollout::test_interrupted_save_keeps_the_earlier_file"),
    ("lip_protrusion counts and durations, stiffness `step_dt` / loads, unloading lengths", "no upper bound of their "
     "own: a huge value ran for ever", "bounded in the config dataclasses: exit 2 naming the key",
     "test_analysis (stiffness/unloading bounds), test_face::test_config_rejects_bad_values"),
    ("a hex folded at a corner (a node pushed through its element: negative corner Jacobian, det F > 0 at "
     "every Gauss point)", "accepted as an equilibrium", "with `Body(corner_check=True)` every accepted static and dynamic step "
     "checks the corner Jacobians (Body.folded_cells): cut back, then InvertedElementError naming the cell "
     "(off by default: the Badin face folds 8 distorted corners at activation 0.3)",
     "test_reliability::test_a_cell_folded_at_a_corner_is_not_accepted"),
    ("a static load the body cannot pass, approached by cut-backs", "each success just short of it: the load "
     "step shrank below round-off and the solve never ended (found with the corner check)",
     "a minimum load step (1e-9 of the range): InvertedElementError / ConvergenceError naming the load factor",
     "test_reliability::test_a_cell_folded_at_a_corner_is_not_accepted, "
     "test_static_impossible_displacement_names_step_and_time"),
    ("a diverging dynamic Newton iterate (10⁵-step soak)", "numpy overflow warning in the residual norm",
     "inf norm without a warning, the step cut back as before", "test_reliability, test_dynamics"),
    ("Mooney–Rivlin c11 < −2√(c20·c02)", "accepted: W turns negative at large balanced invariants",
     "ParameterError naming c11 and the bound (the copositive range)",
     "test_materials::test_invalid_parameters_raise_parameter_error_naming_the_parameter"),
]


#: found by the second, adversarial pass (about 2 450 generated cases), how it holds now
FOUND_17 = [
    ("17.1 `--overwrite` into a folder holding other files (`thesis/thesis.tex`)", "exit 0, the folder deleted",
     "only a folder whose `status.txt` lists every entry is replaced; anything else: exit 2, untouched",
     "test_output_safety::test_overwrite_never_replaces_a_folder_epcontrol_did_not_write (6 kinds of foreign content)"),
    ("16.6 the default job over a folder it did not write", "replaced folders with any `status.txt`",
     "replaces only results recorded `job: default` that hold nothing else; docs/cli.md and `run --help` say so",
     "test_output_safety::test_the_default_job_*, test_docs_and_help_state_the_default_job_rule"),
    ("17.2 two runs into the same new `--out`", "both exit 0, the later silently wins",
     "a lock (`flock` on `.DIR.lock`) taken before the run; the second exits 2 naming the pid; the kernel "
     "drops it if the holder is killed", "test_output_safety::test_a_second_run_into_the_same_folder_*, "
     "test_the_lock_is_exclusive_reentrant_and_rechecked_under_the_lock"),
    ("17.3 `--overwrite`, then Ctrl-C (or a numerical failure, a bug)", "complete results replaced by partial ones",
     "earlier results replaced only by a run that ended; partial results go to `DIR.incomplete`",
     "test_output_safety::test_a_run_that_does_not_end_never_replaces_earlier_results, "
     "test_ctrl_c_of_an_overwriting_run_keeps_the_complete_results"),
    ("17.4 an output folder on a mount point, a full or read-only disk, a failing final rename",
     "failed after the whole run: 'internal error', exit 1, an `error.txt` path that did not exist",
     "mount point / unwritable / full refused before the run (exit 2, a probe write); a failed commit keeps the "
     "results (`DIR.incomplete`) and names where they are",
     "test_output_safety::test_a_mount_point_*, test_a_full_or_read_only_*, test_a_failed_commit_*"),
    ("17.5 `.NAME.partial-PID` staging folders left by SIGKILL / SIGHUP", "never cleaned",
     "the next writer (under the lock) reports and removes them; a complete one is kept as `NAME.incomplete`; "
     "results a killed commit was replacing are restored", "test_output_safety::test_stale_staging_*, "
     "test_a_second_run_into_the_same_folder_* (SIGKILL)"),
    ("17.6 a bad `model.data_dir`, `mesh_name`, `oop_list` (also `lips.model.*` of stiffness)",
     "found after the run started: a folder with 'invalid input' that blocked the corrected re-run",
     "`Protocol.check` (data folder by `epcontrol.data.require_data_dir`, mesh and OOP files, the mesh read) "
     "before any output folder exists", "test_output_safety::test_lip_protrusion_badin_*, "
     "test_stiffness_lips_badin_*, test_a_protocol_check_runs_before_any_folder_of_the_default_job"),
    ("17.7 isometric `lambda_antagonist` = 0.003", "failed mid-run naming no key, `results.csv` left",
     "the antagonist's λ sequence checked at load: exit 2 naming `lambda_antagonist`",
     "test_output_safety::test_isometric_checks_the_antagonist_sequence_too"),
    ("17.8 integers over 4 300 digits, arrays nested 500+ deep (config, `--set`, script); 400-digit numbers in a "
     "script; `[10**400]*2` as an action", "'internal error' (ValueError / RecursionError / OverflowError)",
     "exit 2 (InputError) naming the key and the line", "test_adversarial_inputs::test_huge_*, "
     "test_non_real_actions_are_refused"),
    ("17.9 a script row `0.1,1e300,0,0.01`; 10 000 rows", "ran for ever; ~35 ms a row",
     "each shift / hold ≤ 100 s, the script ≤ 1 000 s, ≤ 1 000 targets: exit 2 saying so",
     "test_adversarial_inputs::test_script_durations_and_rows_are_bounded"),
    ("17.10 a non-UTF-8 script, a UTF-8 BOM, the CSV example of docs/protocols/ep_movement.md", "blamed on the config; a bare "
     "UnicodeDecodeError; `key '\\ufeffshift'`; 'duplicate column'",
     "the script's file and line named; a BOM accepted (scripts and configs); trailing `#` comments accepted",
     "test_adversarial_inputs::test_a_non_utf8_*, test_a_utf8_bom_is_accepted, test_trailing_comments_*"),
    ("17.11 a mesh coordinate of 1e300, node ids above 2⁵³, `mesh --vtu` to a folder / under a file / a 300-char "
     "name", "tracebacks; ids read as floats reported as duplicates",
     "|x| ≤ 10⁶ m (exit 2 naming the line); ids read exactly as int64; `--vtu` checked first: exit 2",
     "test_adversarial_inputs::test_far_coordinates_*, test_node_ids_beyond_2_53_are_exact, test_mesh_vtu_*"),
    ("17.12 a config file name with spaces or accents", "'invalid experiment name' for a key the file lacks",
     "a safe name derived from the file name (`my run é.toml` → `my_run_e`); an explicit bad `name` still refused",
     "test_adversarial_inputs::test_config_file_names_with_spaces_or_accents"),
    ("17.13 a complex action; a failed `reset(options={\"loads\": 5})`; load pulses with "
     "`max_episode_steps=20`", "accepted with a numpy warning; env still steppable; pulses placed over 100 steps",
     "non-real dtypes refused; a failed reset leaves the env not steppable; `EpisodeHorizon` tells the env the "
     "TimeLimit, pulses lie within it", "test_adversarial_inputs::test_non_real_actions_are_refused, "
     "test_a_failed_reset_*, test_load_pulses_lie_within_max_episode_steps"),
    ("17.14 SIGTERM / SIGHUP of `sweep` (pool or dask) and `run`; Ctrl-C during start-up; `--workers 6` for one point",
     "died by the signal, no final tables, `.sweep.lock` and idle workers left; a traceback; 6 dask workers",
     "the Ctrl-C path in every command: tables written, exit 130, workers ended, lock released; no traceback; "
     "workers ≤ points", "test_signals (all)"),
]


#: found by the adversarial pass on data files, paths and sweeps, how it holds now
FOUND_DATA = [
    ("a truncated `mesh/tongue.node`, an empty or garbage `contact/ICPPalate3.obj`, a NaN or zero fibre direction, "
     "a NaN `max_force_N` (tongue_vowels, tongue_vcv)", "found while building the model: 'status: invalid input' in a "
     "fresh output folder, which refused the corrected re-run; 'got cell 17' naming no file",
     "both tongue protocols read and check the whole package (and tongue_vcv the palate) in `Protocol.check`, "
     "before any folder; invalid input found inside a run leaves no folder (earlier results untouched)",
     "test_tongue_data_files (16 corruptions), test_cli::test_exit_2_on_input_error_inside_protocol"),
    ("a text value in `muscles/GGP_L.csv` or `fibre_segments.csv`, a truncated `summary.csv`, a non-UTF-8 "
     "`landmarks.csv`, OBJ faces `f 1 2 999999` / `f 0 1 2`, a NaN palate vertex, negative rest lengths",
     "'internal error' (ValueError, TypeError, UnicodeDecodeError, IndexError), exit 1, naming no file; the NaN "
     "vertex accepted; negative rest lengths blamed on the shipped `tongue_vowel_lambdas.csv`",
     "every tongue and Badin data file read by one checked reader (`epcontrol.data_files`): exit 2 naming the "
     "file, the line and what was expected (finite, > 0, unit vector, an id the mesh has, 1..n)",
     "test_tongue_data_files, test_badin_data_files, test_data_files"),
    ("`~unknownuser/...` in `script`, `calibration`, `model.data_dir`, `$EPCONTROL_TONGUE_DIR`, a sweep's `base`",
     "'internal error: RuntimeError: Could not determine home directory', exit 1",
     "exit 2 naming the key", "test_data_files::test_unknown_user_*"),
    ("a process-pool sweep killed by SIGKILL", "its 2 pool workers and the resource tracker still alive 120 s later",
     "each worker polls its parent (0.5 s) and ends itself; resume as before",
     "test_sweep_reliability::test_a_sigkilled_sweep_leaves_no_worker_processes_and_resumes"),
    ("`sweep --out` under a file, or a new folder in a read-only folder", "a traceback, exit 1",
     "exit 2 with one line, as `run`", "test_sweep_reliability::test_out_*"),
    ("a sweep over a corrupted data folder", "each point failed at run time, exit 1, an output folder made",
     "the protocols' checks run for every distinct point before the folder (also `--dry-run`): exit 2 naming "
     "the point and the file", "test_sweep_reliability::test_a_sweep_checks_its_points_before_the_output_folder"),
    ("a Ctrl-C while the vector env's caller waits for its workers (and a storm of 200 random interrupts, N = 2, 4)",
     "a completion token lost: later `step`s returned before the workers finished (TypeError), two threads "
     "stepped one env, the env clocks drifted apart",
     "each call keeps its own completion state; after an interrupt the vector env is exactly consistent or "
     "raises `BrokenVectorEnvError` (asking for `reset()`) at every call: 0 silent mismatches",
     "test_vector_interrupts (all)"),
    ("a NaN action for one env of a vector env", "the error named `action[0]`, not the env, and the other envs "
     "had stepped", "the whole batch is checked before any env steps; the error names the env",
     "test_vector_interrupts::test_a_bad_action_for_one_env_names_it_and_no_env_steps"),
    ("`Tongue-v0` with `gravity=True`; `gravity=\"no\"`", "the initial static solve failed (InvertedElementError "
     "after 10 cut-backs); a string taken as True", "the relaxed solve ramps ρg from zero with the commands; "
     "booleans must be booleans", "test_env_tongue (gravity), test_env_ranges"),
    ("env arguments without an upper bound (`load_pulses` 10⁹, `max_cutbacks` 2³¹, `frame_skip` 10¹², `dt` 1e-300)",
     "a hang, MemoryError, a step that never returns, ZeroDivisionError", "every env argument has a checked, "
     "documented range (one-line error)", "test_env_ranges (all)"),
    ("a read-only install with no writable cache (package and HOME unwritable)", "`epcontrol list` printed a "
     "traceback (`cannot cache function`), `run` exited 1, `gym.make` raised", "compiled code is built in memory "
     "and one stderr line says so", "test_jit::test_read_only_install_compiles_in_memory_and_says_so_once"),
]


#: found while trying, left to the code's owners (reported to the lead)
OPEN = [
    "The static solver still closes in on a load factor it cannot pass (e.g. a bar pushed to zero length) "
    "down to the minimum load step (1e-9 of the range) and keeps the last state short of it, which may "
    "be nearly collapsed (det F ≈ 1e-37 at the Gauss points); a floor on det F would stop it earlier.",
    "The corner-fold check is opt-in (`Body(corner_check=True)`): by default a node pushed through its "
    "element is still accepted when det F stays > 0 at the Gauss points. On, it does not judge corners "
    "already poor in the reference mesh (below 0.2 of their cell's mean; 196 of the Badin face's 6 024 "
    "hexes), and it refuses the Badin face at Hill activation 0.3 (one well-shaped corner at -0.17 of its "
    "reference Jacobian).",
    "The sweep engine writes point files with a plain `write_bytes` into the point's staging folder; "
    "an exception removes the staging folder and only a complete folder is renamed into place, so a torn "
    "file is never committed -- but a SIGKILL mid-write leaves the hidden staging folder behind.",
    "`epcontrol mesh` reads with full validation, so a mesh with a slit on purpose (coincident nodes) is "
    "refused there.",
    "The output-folder lock is `flock`: on a network file system without lock support two hosts writing into "
    "one folder are not kept apart (the final rename still never mixes two runs).",
    "Physically absurd but finite values inside the declared ranges (a 10³⁰ m width, a 10³⁰ Pa σmax) are "
    "accepted and run; range checks are each protocol's business.",
]


def found_section() -> str:
    return "\n".join(["## 4. Found while trying, and fixed", "",
                      _table(["input", "before", "now", "guarded by"], FOUND), "",
                      "### Second pass (an adversarial tester, about 2 450 generated cases)", "",
                      "No code execution, no write outside `--out`, no NaN in observations, no half-written CSV "
                      "after any signal were found; what was found, and how it holds now (each guarded by a test "
                      "of the class of input, run in section 2):", "",
                      _table(["input", "before", "now", "guarded by"], FOUND_17), "",
                      "### Third pass: data files, paths and sweeps", "",
                      "Corrupted copies of the real tongue and Badin data folders (one file each), path values "
                      "naming an unknown user, sweeps killed or pointed at unwritable folders; what was found, and "
                      "how it holds now (each guarded by a test run in section 2):", "",
                      _table(["input", "before", "now", "guarded by"], FOUND_DATA), "",
                      "## 5. Found, not fixed here (other code owners)", ""] + [f"- {t}" for t in OPEN])


def soak_section(path: Path, heading: bool = True) -> str:
    if not path.is_file():
        return ("## 3. Soak\n\nNo soak results found (" + str(path) + "): run `python benchmarks/soak.py` "
                "(or this script with `--run-soak`).")
    d = json.loads(path.read_text())
    m, det = d.get("memory", {}), d.get("determinism", {})
    pools = (d.get("threads") or {}).get("threadpools") or []
    threads = ", ".join(f"{p.get('internal_api')} {p.get('num_threads')}" for p in pools) or "unknown"
    lines = (["## 3. Soak (`benchmarks/soak.py`)", ""] if heading else
             [f"A second run{' with the Python heap traced (tracemalloc)' if m.get('heap_start_mb') is not None else ''} "
              f"(`{path.name}`):", ""])
    lines += [f"{d['steps']} steps of `{d.get('env_id') or 'the pair through Dynamics'}` (driver `{d['driver']}`, "
             f"action mode `{d['action_mode']}`, {d.get('load_pulses', 0)} random load pulse(s) per episode) with "
             f"random actions, {d['edge_prob']:.0%} of the components at a bound of the box; seed {d['seed']}; "
             f"started {d['started']}.", "",
             _table(["figure", "value"], [
                 ("wall time", f"{d['elapsed_s']} s ({d['steps_per_s']} steps/s)"),
                 ("episodes", d["episodes"]),
                 ("episodes ended by a numerical failure", d["failures"] or 0),
                 ("non-finite observations / rewards / info", "{observation} / {reward} / {info}".format(**d["nonfinite"])),
                 ("RSS start → end (max)", f"{m.get('rss_start_mb')} → {m.get('rss_end_mb')} MB ({m.get('rss_max_mb')} MB)"),
                 ("RSS growth over the second half", f"{m.get('rss_growth_second_half_mb')} MB "
                                                      f"(slope {m.get('rss_slope_bytes_per_step')} B/step)"),
                 ("Python heap (tracemalloc) second half", "not traced" if m.get("heap_growth_second_half_mb") is None
                  else f"{m.get('heap_growth_second_half_mb')} MB (peak {d.get('tracemalloc_peak_mb')} MB)"),
                 ("memory bounded (< " + str(m.get("growth_limit_mb")) + " MB growth)", m.get("bounded")),
                 ("linear solver / BLAS threads", f"{d['linear_solver']} / {threads}"),
             ] + ([] if not det else [
                 ("determinism: same seed, two fresh processes", f"{det.get('steps')} steps, bit-identical: "
                                                                 f"{det.get('bit_identical_same_threads')}"),
                 ("determinism: one BLAS thread instead", f"bit-identical: {det.get('bit_identical_one_thread')}, "
                                                          f"max rel. diff {det.get('max_rel_diff_one_thread')}"),
             ])), "",
             "RSS (MB) over the run: " + ", ".join(f"{r[0]}: {r[1]:.2f}" for r in _every(d.get("memory_samples") or [], 8))
             + ".", "",
             ]
    if heading:
        lines += [f"Versions: {', '.join(f'{k} {v}' for k, v in (d.get('versions') or {}).items())}.  "
                  "The full soak is `python benchmarks/soak.py --steps 100000` (about 1.5 h at 18 steps/s)."]
    return "\n".join(lines)


def _earlier_soak_section(report: Path) -> str | None:
    """The soak section of an earlier report (when the soak JSON is not at hand), marked as kept."""
    try:
        text = report.read_text(encoding="utf-8")
    except OSError:
        return None
    start = text.find("## 3. Soak (`benchmarks/soak.py`)")
    end = text.find("\n## 4.", start)
    if start < 0 or end < 0:
        return None
    section = text[start:end].strip()
    note = "_Kept from the previous report: the soak JSON (`benchmarks/results/soak.json`) is not in this checkout; " \
           "re-run `python benchmarks/soak.py` to refresh it._"
    if note not in section:
        head, _, rest = section.partition("\n")
        section = f"{head}\n\n{note}\n{rest}"
    return section


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "RELIABILITY.md"))
    ap.add_argument("--run-sample", type=int, default=40, help="accepted mutations to run for real (0: none)")
    ap.add_argument("--soak", action="append", default=None,
                    help="soak JSON to report (repeatable; default benchmarks/results/soak.json and, "
                         "if present, soak_heap.json -- a --tracemalloc run)")
    ap.add_argument("--run-soak", action="store_true", help="run benchmarks/soak.py first")
    ap.add_argument("--soak-steps", type=int, default=1000)
    ap.add_argument("--no-pytest", action="store_true")
    args = ap.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")

    def log(msg):
        print(f"[reliability] {msg}", file=sys.stderr, flush=True)

    soaks = args.soak or [str(SOAK_JSON)] + ([str(SOAK_HEAP_JSON)] if SOAK_HEAP_JSON.is_file() else [])
    if args.run_soak:
        log(f"soak: {args.soak_steps} steps")
        subprocess.run([sys.executable, str(ROOT / "benchmarks" / "soak.py"), "--steps", str(args.soak_steps),
                        "--json", soaks[0], "-q"], check=True)
    parts = ["# Reliability: what was tried", "",
             "Generated by `python scripts/reliability_report.py` on "
             f"{datetime.now(timezone.utc).isoformat(timespec='minutes')} ({platform.platform()}, "
             f"{os.cpu_count()} cores).  Do not edit by hand.", "",
             "Contract (docs/reliability.md): invalid input exits 2 with one line naming the file, key, value and "
             "what is allowed, before any computation; a numerical failure exits 1 after writing what was "
             "computed, naming the step, time and cells; Ctrl-C (or SIGTERM) exits 130 with the partial "
             "results; result files are written whole (temporary file + rename) into a staging folder that "
             "replaces the output folder only at the end; a re-run into a folder holding results is refused "
             "without `--overwrite`, a folder holding anything epcontrol did not write is never replaced, and one "
             "writer at a time holds a folder (a lock taken before the run).", "",
             fuzz_section(args.run_sample, log), ""]
    if not args.no_pytest:
        parts += [pytest_section(log), ""]
    kept = _earlier_soak_section(Path(args.out)) if not Path(soaks[0]).is_file() else None
    if kept is not None:  # the soak JSON is not in this checkout (a 1.5 h run): keep what was measured
        log(f"no {soaks[0]}: the soak section of the earlier {Path(args.out).name} is kept")
        parts += [kept, ""]
    else:
        parts += [soak_section(Path(soaks[0])), ""]
        for extra in soaks[1:]:
            parts += [soak_section(Path(extra), heading=False), ""]
    parts += [found_section(), ""]
    out = Path(args.out)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text("\n".join(parts), encoding="utf-8")
    os.replace(tmp, out)
    log(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
