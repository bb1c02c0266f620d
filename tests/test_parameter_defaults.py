"""Every entry point's default of every muscle-law and tissue parameter agrees, or the difference is named.

Collected: the law and material dataclasses, the model and env constructors (their signature
defaults, and the fields of a default parameter object they take), the lumped-law functions
and constants, the protocols' config-class defaults (nested ones included) and the shipped
experiment TOMLs.  Each value is filed under its law's parameter ("DLM.mu", "Hill.tau_act");
a value that differs from the law's own default fails unless :data:`INTENDED` names it.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import tomllib
from pathlib import Path

import pytest

import epcontrol

#: parameter names, and the config keys that are another name of one
PARAMS = ("sigma_max", "lc", "mu", "fv", "td", "stretch", "lofl", "llin", "p1", "p2", "tau_act", "tau_deact",
          "c10", "c20", "bulk_ratio", "G1", "G2")
ALIASES = {"step_mu": "mu"}
HILL_ONLY = {"lofl", "llin", "p1", "p2", "tau_act", "tau_deact"}
HILL_OWNERS = {"HillActive", "BlemkerFibre", "HillParameters"}
#: the passive tissue's parameters (the Mooney–Rivlin matrix and Criscione's shear of the bodies)
TISSUE = {"c10", "c20", "bulk_ratio", "G1", "G2"}

#: (parameter, value) -> (where: label prefixes allowed to hold it, why)
INTENDED = {
    ("DLM.sigma_max", 1.0e5): (("OOPLaw", "LipProtrusionEnv", "badin_face", "parametric_lips", "FaceModel",
                                "lip_protrusion", "stiffness:lips", "lip_protrusion.toml", "lip_protrusion_badin.toml",
                                "stiffness.toml:lips"),
                               "the lips' OOP muscle has its own σmax (both muscle models)"),
    ("DLM.lc", None): (("OOPLaw", "LipProtrusionEnv", "badin_face", "parametric_lips", "FaceModel", "lip_protrusion",
                        "stiffness:lips"),
                       "None: lc = l0/4 of the lips' own rest length"),
    ("DLM.td", 0.025): (("ep_movement", "rc_script.toml"), "the EP-movement protocol is a study with a reflex delay"),
    ("Tissue.c10", 1037.0): (("TongueTissue", "TongueModel", "tongue_"), "the tongue's tissue: its data source's values"),
    ("Tissue.c20", 486.0): (("TongueTissue", "TongueModel", "tongue_"), "the tongue's tissue: its data source's values"),
    ("Tissue.bulk_ratio", 100.0): (("FaceTissue", "FaceModel", "badin_face", "parametric_lips", "lip_protrusion",
                                    "stiffness:lips", "stiffness.toml:lips"),
                                   "the face's K = 100·c10 (ν ≈ 0.495, lock-free with mean dilatation)"),
    ("Tissue.bulk_ratio", 1.0e4): (("verification",), "the verification cases' near-incompressible matrix (Locking: "
                                                       "K/µ, another ratio under the same key)"),
}

ROOT = Path(epcontrol.__file__).resolve().parent


def _law(owner: str, name: str) -> str:
    if name in TISSUE:
        return "Tissue"
    return "Hill" if name in HILL_ONLY or owner in HILL_OWNERS else "DLM"


def _walk(label: str, owner: str, obj, out: list) -> None:
    """File the parameter fields of a dataclass instance (recursing into nested ones)."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            _walk(f"{label}.{f.name}" if label else f.name, type(v).__name__, v, out)
            continue
        name = ALIASES.get(f.name, f.name)
        if name in PARAMS:
            out.append((f"{label}.{f.name}" if label else f.name, owner, name, v))


def _class_defaults(cls, label: str, out: list) -> None:
    """The default of each field of dataclass ``cls`` (default_factory called)."""
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            v = f.default
        elif f.default_factory is not dataclasses.MISSING:
            v = f.default_factory()
        else:
            continue
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            _walk(f"{label}:{f.name}", type(v).__name__, v, out)
            continue
        name = ALIASES.get(f.name, f.name)
        if name in PARAMS and not isinstance(v, list):
            out.append((f"{label}.{f.name}", cls.__name__, name, v))


def _signature_defaults(fn, label: str, owner: str, out: list) -> None:
    for p in inspect.signature(fn).parameters.values():
        v = p.default
        if v is inspect.Parameter.empty:
            continue
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            _walk(f"{label}({p.name})", type(v).__name__, v, out)
        elif p.name in PARAMS and not (v is None and owner == "DLM"):
            out.append((f"{label}({p.name})", owner, p.name, v))


def _toml_values(path: Path, out: list) -> None:
    def walk(prefix, table):
        for k, v in table.items():
            if isinstance(v, dict):
                walk(f"{prefix}{k}.", v)
            elif ALIASES.get(k, k) in PARAMS and not isinstance(v, list):
                out.append((f"{path.name}:{prefix}{k}", "toml", ALIASES.get(k, k), v))
    walk("", tomllib.loads(path.read_text(encoding="utf-8")))


def collect() -> list:
    """(label, owner, parameter name, value) of every default found."""
    out: list = []
    from epcontrol import muscles

    for cls in (getattr(muscles, n, None) for n in ("DLMParameters", "HillParameters")):
        if cls is not None:
            _class_defaults(cls, cls.__name__, out)
    from epcontrol.fem import materials
    from epcontrol.fem.muscle import Muscle
    from epcontrol.models import face, lips, muscle_model, tongue
    from epcontrol.models.bar import FibreBar
    from epcontrol.models.pair import MusclePair
    from epcontrol.muscles import hill, lambda_model

    for cls in (muscle_model.MuscleLaw, face.OOPLaw, tongue.TongueLaw, materials.DLMActive, materials.HillActive,
                materials.BlemkerFibre, Muscle, muscle_model.PassiveTissue, face.FaceTissue, tongue.TongueTissue,
                materials.CriscioneShear):
        _class_defaults(cls, cls.__name__, out)
    for cls in (MusclePair, FibreBar, face.FaceModel, tongue.TongueModel):
        _signature_defaults(cls.__init__, cls.__name__, "DLM", out)
    for fn in (face.badin_face, lips.parametric_lips, tongue.group_parameters):
        _signature_defaults(fn, fn.__name__, "DLM", out)
    for mod in (lambda_model, hill):
        for n, fn in inspect.getmembers(mod, inspect.isfunction):
            if fn.__module__ == mod.__name__ and not n.startswith("_"):
                _signature_defaults(fn, f"{mod.__name__.rsplit('.', 1)[1]}.{n}",
                                    "HillParameters" if mod is hill else "DLM", out)
    out += [("lambda_model.LC_3D", "DLM", "lc", lambda_model.LC_3D), ("lambda_model.MU", "DLM", "mu", lambda_model.MU),
            ("lambda_model.FV_PARAMETERS", "DLM", "fv", lambda_model.FV_PARAMETERS)]
    out += [(f"hill.{n}", "HillParameters", n.lower(), getattr(hill, n)) for n in ("LOFL", "LLIN", "P1", "P2")]
    out += [("hill.TAU_ACT", "HillParameters", "tau_act", hill.TAU_ACT),
            ("hill.TAU_DEACT", "HillParameters", "tau_deact", hill.TAU_DEACT)]

    from epcontrol.envs.lips import LipProtrusionEnv
    from epcontrol.envs.pair import DEFAULT_LAW, MusclePairEnv
    from epcontrol.envs.tongue import TongueEnv

    for cls in (MusclePairEnv, TongueEnv):
        _signature_defaults(cls.__init__, cls.__name__, "DLM", out)
    _signature_defaults(LipProtrusionEnv.__init__, "LipProtrusionEnv", "OOPLaw", out)
    _walk("MusclePairEnv.DEFAULT_LAW", "MuscleLaw", DEFAULT_LAW, out)

    from epcontrol import protocols

    protocols.load_builtin()
    for name, proto in sorted(protocols.REGISTRY.items()):
        _class_defaults(proto.config_class, name, out)
    for path in sorted((ROOT / "experiments").glob("*.toml")):
        _toml_values(path, out)
    return out


def _same(a, b) -> bool:
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(a, b, rel_tol=0.0, abs_tol=0.0)
    return a == b


def _reference(entries) -> dict:
    """parameter -> the law's own default: the parameter dataclass's, else the most common value."""
    by: dict = {}
    for label, owner, name, v in entries:
        by.setdefault(f"{_law(owner, name)}.{name}", []).append((label, v))
    ref = {}
    for key, vals in by.items():
        own = [v for label, v in vals if label.startswith(("DLMParameters.", "HillParameters."))]
        if own:
            ref[key] = own[0]
        else:
            counts = []
            for _, v in vals:
                for c in counts:
                    if _same(c[0], v):
                        c[1] += 1
                        break
                else:
                    counts.append([v, 1])
            ref[key] = max(counts, key=lambda c: c[1])[0]
    return ref


def _intended(key, label, v) -> bool:
    for (k, value), (where, _) in INTENDED.items():
        if k == key and _same(value, v) and label.startswith(where):
            return True
    return False


def test_every_default_agrees_with_its_law():
    entries = collect()
    assert len(entries) > 60, "the collection found too few defaults to mean anything"
    ref = _reference(entries)
    bad = []
    for label, owner, name, v in entries:
        key = f"{_law(owner, name)}.{name}"
        if not _same(v, ref[key]) and not _intended(key, label, v):
            bad.append(f"{label} = {v!r} but {key} = {ref[key]!r}")
    assert not bad, "defaults that disagree (fix one, or name the difference in INTENDED):\n" + "\n".join(bad)


def test_every_intended_difference_is_still_there():
    """A stale INTENDED row (no entry holds that value any more) fails too."""
    entries = collect()
    for (key, value), (where, why) in INTENDED.items():
        assert why
        hits = [label for label, owner, name, v in entries
                if f"{_law(owner, name)}.{name}" == key and _same(v, value) and label.startswith(where)]
        assert hits, f"INTENDED {key} = {value!r} matches no default any more"


def test_the_collection_sees_the_known_entry_points():
    labels = {label for label, *_ in collect()}
    for expected in ("PassiveTissue.G1", "FaceTissue.c10", "force_length.toml:tissue.c20", "MuscleLaw.mu", "OOPLaw.mu", "TongueLaw.mu", "DLMActive.mu", "MusclePairEnv.DEFAULT_LAW.mu",
                     "LipProtrusionEnv(mu)", "ep_movement.mu", "stiffness:pair.step_mu", "ep_movement.toml:mu",
                     "hill.TAU_ACT", "lip_protrusion:oop.sigma_max"):
        assert expected in labels, expected


@pytest.mark.parametrize("owner", ["DLMParameters", "HillParameters"])
def test_each_parameter_field_declares_its_unit(owner):
    from epcontrol import muscles

    for f in dataclasses.fields(getattr(muscles, owner)):
        if f.type in ("float", float):
            assert f.metadata.get("unit"), f"{owner}.{f.name} has no unit"
