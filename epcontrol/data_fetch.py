"""Download a data set from its public upstream repository: ``epcontrol data fetch``.

The files of each data set (:data:`epcontrol.data.DATASETS`) are taken from
artisynth/artisynth_models at one pinned commit (the commit the data READMEs name), each
checked against the package's sha256 below; the derived files (id lists, muscle tables) are
then computed from them by :mod:`epcontrol.data_derive`.  The folder is written beside its
destination under a temporary name and renamed at the end, so a failed fetch leaves nothing;
an existing folder is replaced only when an earlier fetch wrote it (its :data:`MARKER`).

The base URL of the raw files is ``https://raw.githubusercontent.com``; ``--mirror URL`` or
``$EPCONTROL_DATA_MIRROR`` replaces it (a file's URL is ``<mirror>/<owner>/<repo>/<commit>/<path>``),
and a local folder given instead is read as a checkout of the repository (``<folder>/<path>``).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .data import DATASETS, checkout_candidates
from .errors import InputError

__all__ = ["COMMIT", "DEFAULT_MIRROR", "MARKER", "MIRROR_ENV", "REPOSITORY", "SOURCES", "Source",
           "default_destination", "fetch", "fetch_command", "file_url", "sha256_of"]

REPOSITORY = "artisynth/artisynth_models"
COMMIT = "bcda205032fb338e6bf00f3b81e60e9a0826641a"
DEFAULT_MIRROR = "https://raw.githubusercontent.com"
MIRROR_ENV = "EPCONTROL_DATA_MIRROR"
MARKER = ".epcontrol-fetch.json"
TIMEOUT_S = 60.0

_ROOTS = {"tongue": "src/artisynth/models/tongue3d", "badinface": "src/artisynth/models/face"}


@dataclass(frozen=True)
class Source:
    """One upstream file: where it goes in the data folder (``local``; None: read by a derivation
    only), its path in the repository and its sha256."""

    local: str | None
    upstream: str
    sha256: str


def _table(dataset: str, rows) -> tuple:
    root = _ROOTS[dataset]
    return tuple(Source(loc, up[1:] if up.startswith("/") else f"{root}/{up}", h) for loc, up, h in rows)


SOURCES = {
    "tongue": _table("tongue", (
        ("LICENSE", "/LICENSE",
         "cf8c3cf168bb2661cf51ca26159e2203e2e7d0158ec20d17409abb565a3f8294"),
        ("bc/ICPHyoid3.obj", "geometry/ICPHyoid3.obj",
         "8182553cd37e478f10c43f2841ae9b5760ae5bf73b5377c21c05d5522246d70a"),
        ("bc/ICPJaw3.obj", "geometry/ICPJaw3.obj",
         "e99a80e4d1c8452e8cd9d4d8a22b09b8c3ee07bb14e579584d2058a03b78dd50"),
        ("bc/hyoidAttachments.txt", "geometry/hyoidAttachments.txt",
         "c169f7410c5e72fde30e26a6e123de8051317d6b6d9fde139d0b8db377cfa2a3"),
        ("bc/jawAttachments.txt", "geometry/jawAttachments.txt",
         "18f765b801ed4f0de6af8af4c0cc5648d9228be746ad00cec2e8f5e999ee1185"),
        ("contact/ICPPalate3.obj", "geometry/ICPPalate3.obj",
         "0405587f8534c934a27383aa2b58beeb917cc803d68dadcc4874449130361b9d"),
        ("mesh/tongue.elem", "geometry/tongue.elem",
         "8e9e5d2783591495f7ba724183729f4747190b96f32a3cdb7bd7c6ce0e1b53c4"),
        ("mesh/tongue.node", "geometry/tongue.node",
         "4a3610eff69e5086615f64c979fef4a3ca33d6f8823963150fa1ecd5950a8eb9"),
        ("muscles/CreateMuscles.mac", "geometry/CreateMuscles.mac",
         "1f3569bd44e84ac2b37a8c20d624ce412f1dfc0661012869200ab3ad1b3b3d18"),
        ("muscles/Fibers.mac", "geometry/Fibers.mac",
         "cc9ade837523949a493431b937b08037b669ef25502c40da8d5bcd21de6f22e2"),
        ("muscles/MuscleMaxForce.txt", "geometry/MuscleMaxForce.txt",
         "13a25bcd0a3096b0641e13bd8d7b44e263d032382c2111363c8822749d851a4c"),
        ("muscles/MuscleMaxForce40.txt", "geometry/MuscleMaxForce40.txt",
         "6d0195c4250a126a20d3c14285018b7cd7149b9d356e59ce38a2c3f3291222ef"),
        (None, "geometry/tongueContourNodes.txt",
         "e71df986ecc42d70b0ee0f0cc1268199cf203b6fda1552ef6ba58059138cb4eb"),
    )),
    "badinface": _table("badinface", (
        ("LICENSE", "/LICENSE",
         "cf8c3cf168bb2661cf51ca26159e2203e2e7d0158ec20d17409abb565a3f8294"),
        ("bc/cheek_free_nodes.nodenum", "geometry/cheek_free_nodes.nodenum",
         "e8b9b8aef1fba2ca2cf659d5e96e605508262a7e3373ba30193310b02ea300a1"),
        ("bc/edge_nodes.nodenum", "geometry/edge_nodes.nodenum",
         "6884abbde53558fce836a69a5fbd57cb5f08cf514cf6e247e78e8370b75569ee"),
        ("bc/face_jaw_attachments.txt", "geometry/face_jaw_attachments.txt",
         "22aff0641675d6776e9d8e4653c94ef86ebe0d2165d65bcadef2c1fc1292979d"),
        ("bc/internal_face_nodes.nodenum", "geometry/internal_face_nodes.nodenum",
         "4ff777811a0ce172a6388946ca681bcd4b7af3d950759bc7670cfdb701e349bb"),
        ("bc/lip_free_nodes.nodenum", "geometry/lip_free_nodes.nodenum",
         "1be344933a7e83c66628b4b33f19dfea05c0f017694a0ed0aa7627857c7a262c"),
        ("bc/nose_free_nodes.nodenum", "geometry/nose_free_nodes.nodenum",
         "4da22c6978cef5f5a8b2ec8e34584f3502cb62fdca1a0f27d0f191febff4feff"),
        ("bc/nose_nodes_to_fix.txt", "geometry/nose_nodes_to_fix.txt",
         "0657808b77ed886cbc8d58beada664703ea508e312f1ea6e77e7fd07ec5f8f18"),
        ("bc/zygomatic_ligament_attachments.txt", "geometry/zygomatic_ligament_attachments.txt",
         "627c78ba5ff0a7846f9f5df976606ecaf35922b092111cae2a8a059dce971ab4"),
        ("contact/badinjaw.obj", "geometry/badinjaw.obj",
         "a903416d0efc2b4458c53ea1683921a3abf55b1e915c9cb900adebd9c6e5457b"),
        ("contact/badinmaxilla.obj", "geometry/badinmaxilla.obj",
         "467e9fc810ed874b59e293fcf6a6966a90e39561beda43b454c5045d879ee4e2"),
        ("contact/face_collisionSurf_lowerLip_reduced.ply", "geometry/face_collisionSurf_lowerLip_reduced.ply",
         "7414fe34343b5b58a02a79999ee640d54d1a74ae2748d7219e1d4755324f320b"),
        ("contact/face_collisionSurf_upperLip_reduced2.ply", "geometry/face_collisionSurf_upperLip_reduced2.ply",
         "9a34426e536f232c64a240aac42eff916154f939c276845ac3695cd34954a784"),
        ("mesh/badinface_oop_csa_midsagittal.elem", "geometry/badinface_oop_csa_midsagittal.elem",
         "5fa5676f248a46d613ea52c3330ea341ff00e880a2f639da097f717c992b2af5"),
        ("mesh/badinface_oop_csa_midsagittal.node", "geometry/badinface_oop_csa_midsagittal.node",
         "dbb0b877e9b4d3644de0d8cf6d02a3564c82837b91a78722fef50047746a06cb"),
        ("muscles/face_muscles_CH_with_LLS.node", "geometry/face_muscles_CH_with_LLS.node",
         "5ce873b855529e8cd7a38b00ad1eef6ec49bf4b3c65b812510903165444919a9"),
        ("muscles/face_muscles_topology_flynn.mac", "geometry/face_muscles_topology_flynn.mac",
         "15d6a34fd797be605dc6d5be443f24d06eb14a1c32f49f8737ee5ec9f1c71429"),
        ("oop/4Mu_elements.txt", "geometry/oop/4Mu_elements.txt",
         "a072ea5791c947a169702e1398bcd8adbcff0e0c5ae020d4cffddeebc016067e"),
        ("oop/5Du_elements.txt", "geometry/oop/5Du_elements.txt",
         "9c294cb04279c9dae77f6edff8d319e7d69be1f5289615ae2ca73659a71c67d5"),
        ("oop/5Ml_elements.txt", "geometry/oop/5Ml_elements.txt",
         "5b30b36c06915deab1ef2ba55f4f65a70c65499715cf81c57d7a2461b5746f80"),
        ("oop/5Mu_elements.txt", "geometry/oop/5Mu_elements.txt",
         "bea048e25a81c5b06f469ef319feb99ca537585e0baef51ddc572703e37e03b4"),
        ("oop/5Su_elements.txt", "geometry/oop/5Su_elements.txt",
         "13309f07b8ffa53b04b52aeed72e48e51195d3b6e7c669b5eb0bbb86053a1a7e"),
        ("oop/6D_elements.txt", "geometry/oop/6D_elements.txt",
         "7e0b38866fddd5e49e1c1bd9183a85a2f32ce6d0958e608aae59d7e4e8f597fa"),
        ("oop/6Dl_elements.txt", "geometry/oop/6Dl_elements.txt",
         "f7529b20a9e81c709a54afbcd9dbd16a8d3f4fd8e119ccad32d4bc256e7e12f5"),
        ("oop/6Du_elements.txt", "geometry/oop/6Du_elements.txt",
         "b5e772a9cc84a5e84d4370f898c3042422f35e45c50d94f654a12aabaab12ca5"),
        ("oop/6M_elements.txt", "geometry/oop/6M_elements.txt",
         "a5c96d3a6bd549bb3580a34398218fdc693696b398ab565632f3da1ef2da81fb"),
        ("oop/6Ml_elements.txt", "geometry/oop/6Ml_elements.txt",
         "3b03df882a1c7ebed318e7cef0ce0f23229129a5dc648bbe1cfb57c3c0078443"),
        ("oop/6Mu_elements.txt", "geometry/oop/6Mu_elements.txt",
         "015d34cbb00da7152033706e4377690d76bcfefbbdc518db6bcfe9d298b26b4c"),
        ("oop/6S_elements.txt", "geometry/oop/6S_elements.txt",
         "f25d054a75e9c4c683a1ade9d69d0b5c52b023f9071a77b7af8610a0fe0b16b0"),
        ("oop/6Sl_elements.txt", "geometry/oop/6Sl_elements.txt",
         "b3529c1021affbc3f95c784af33e455eaee51753b3dab4359fb2e1078c4ed9a5"),
        ("oop/6Su_elements.txt", "geometry/oop/6Su_elements.txt",
         "f25d50930114b28a5c6e32feefb0ff755014a0215fff5a91b7628e0bc60074e7"),
        ("oop/7D_elements.txt", "geometry/oop/7D_elements.txt",
         "f4d7449e48daf0bcb927a7dc66c59521c1c2a49dd38d401e84b119daa781eeb4"),
        ("oop/7Dl_elements.txt", "geometry/oop/7Dl_elements.txt",
         "e60d44854bfa4257b49a467d781ef3a7b3ace310ff51da2653670a449103ec95"),
        ("oop/7Du_elements.txt", "geometry/oop/7Du_elements.txt",
         "89d6e588ae51ca1cd4bd0087e1ab003486d504e164ee6d752eb364d080bd4cbe"),
        ("oop/7M_corner_elements.txt", "geometry/oop/7M_corner_elements.txt",
         "db1585a61c15950593795ae93170879bff1fb6e9094533d254076cfe426d3c18"),
        ("oop/7M_elements.txt", "geometry/oop/7M_elements.txt",
         "7d05d63f7ea735b407544c9aae85909831cd5053862f0acbb43ab9172277ecd8"),
        ("oop/7Ml_elements.txt", "geometry/oop/7Ml_elements.txt",
         "795388880ab1c987b9cdbd82a2da30ec94151744c26c57d34ee794611817b686"),
        ("oop/7Mu_elements.txt", "geometry/oop/7Mu_elements.txt",
         "5efb5203850f891891fe7590e62bc0ae9c4134e9605e77bcb3a0dd5ec769297f"),
        ("oop/7S_elements.txt", "geometry/oop/7S_elements.txt",
         "390a9b5726b08c3be367ee9b4fd0113fcaac954c74b6fd5179cf671d09f1d23e"),
        ("oop/7Sl_elements.txt", "geometry/oop/7Sl_elements.txt",
         "21c493042d9a12114972a2300771453ad6c110f34046790fd529bafc2ba71581"),
        ("oop/7Su_elements.txt", "geometry/oop/7Su_elements.txt",
         "bb4d3756c3a99c01c00d5eb269169b883150ccbaddc0ffb7f1623a851c506e27"),
        ("oop/87M_elements.txt", "geometry/oop/87M_elements.txt",
         "6697af881db7011d77fdc338e49f06ff411ea5f840b8027a0c3b100e5e543364"),
        ("oop/8D_elements.txt", "geometry/oop/8D_elements.txt",
         "906331b497ff5a37381cdc09ba6fe5f7f536ed91f36e047918d32bc4befbe056"),
        ("oop/8Dl_elements.txt", "geometry/oop/8Dl_elements.txt",
         "568412505f5820ca3b1fb8daa141c2071582288d8881f7e163965468d34eab4c"),
        ("oop/8Du_elements.txt", "geometry/oop/8Du_elements.txt",
         "d4accd9d6dffa9ad6d6c1e761b6a3d33b2800e31d70449f5cdb26934cae5ce77"),
        ("oop/8M_elements.txt", "geometry/oop/8M_elements.txt",
         "ea74a4a446eeedd266a37e8680542b494aa85ac121e2f0ed5807bf787c04c73f"),
        ("oop/8Ml_elements.txt", "geometry/oop/8Ml_elements.txt",
         "f06c1c20c682c429edb5638f1e57c0ac5347d578986b2ecd817369f46ac5cbaf"),
        ("oop/8Mu_elements.txt", "geometry/oop/8Mu_elements.txt",
         "f9441c08e2e0e7db53c0ed149dbe3bc4dd9e5fd91f4942cec0fdbd7b426150e1"),
        ("oop/8S_elements.txt", "geometry/oop/8S_elements.txt",
         "f3ee51525a379163fbdb9195e25a35417e9b88f3af3a6db57f43df06c12bdb9e"),
        ("oop/8Sl_elements.txt", "geometry/oop/8Sl_elements.txt",
         "64c67e2221c98f0068e8abb00b5969aa1525a84b80372aa729a8d401006529aa"),
        ("oop/8Su_elements.txt", "geometry/oop/8Su_elements.txt",
         "19e79c3527df5dc05a1f2180443c9fabc867762542c3675a0040a9b074a94457"),
        ("probes/Probe_protrusion", "data_chenhao/Probe_protrusion",
         "f79a518e78f87aa7e1d2b0f048358a15b9e9c2022a8ae96abd5091cf90459b31"),
        ("probes/inputProbe_MENT", "data_chenhao/inputProbe_MENT",
         "5b6eaf36dd071ecd92b455cf53bfb916fb39e17b83a212eb2640c79bb73cc624"),
        ("probes/inputProbe_OOm", "data_chenhao/inputProbe_OOm",
         "f87cf6ab3e88b987530a9779157d35997135c149194063d57219f9223b692b27"),
        ("probes/inputProbe_RIS", "data_chenhao/inputProbe_RIS",
         "5b6eaf36dd071ecd92b455cf53bfb916fb39e17b83a212eb2640c79bb73cc624"),
        ("probes/oop.txt", "data_chenhao/oop.txt",
         "f6e2eb098697a40f95b3ad292f851e64511e3a3b2bf2ee3593216430e8f6e36e"),
    )),
}


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def fetch_command(dataset: str) -> str:
    """The command line that fetches ``dataset`` (named in messages and ``epcontrol data status``)."""
    return f"epcontrol data fetch {dataset}"


def _mirror(mirror) -> str:
    m = mirror if mirror is not None else os.environ.get(MIRROR_ENV) or DEFAULT_MIRROR
    m = str(m).strip()
    key = "--mirror" if mirror is not None else f"${MIRROR_ENV}" if os.environ.get(MIRROR_ENV) else None
    if not m:
        raise InputError("empty mirror", key=key, allowed="an http(s) base URL or a folder holding a checkout of "
                         f"{REPOSITORY}")
    if "://" in m and not m.startswith(("http://", "https://")):
        raise InputError("unsupported mirror URL scheme", key=key, value=m,
                         allowed=f"http://..., https://... or a local folder holding a checkout of {REPOSITORY}")
    if "://" not in m and not Path(m).expanduser().is_dir():
        raise InputError("mirror folder does not exist", key=key, value=m,
                         allowed=f"an http(s) base URL or a folder holding a checkout of {REPOSITORY}")
    return m.rstrip("/")


def file_url(mirror: str, upstream: str) -> str:
    """The URL (or local path) of an upstream file: ``<mirror>/<owner>/<repo>/<commit>/<path>``
    for an http(s) mirror, ``<folder>/<path>`` for a local checkout."""
    if "://" in mirror:
        return f"{mirror}/{REPOSITORY}/{COMMIT}/{upstream}"
    return str(Path(mirror).expanduser() / upstream)


def _manual_steps(dataset: str) -> str:
    return (f"to fetch by hand: git clone https://github.com/{REPOSITORY} && git -C artisynth_models checkout "
            f"{COMMIT}, then {fetch_command(dataset)} --mirror artisynth_models")


def default_destination(dataset: str) -> Path:
    """``../shared/data/<folder>`` beside the checkout (where :func:`epcontrol.data.find_data_dir`
    looks): beside the package's checkout when it runs from one, else beside the current folder."""
    cands = checkout_candidates(DATASETS[dataset])
    pkg_checkout = Path(__file__).resolve().parents[1]
    return cands[0] if (pkg_checkout / "pyproject.toml").is_file() else cands[1]


def _check_destination(dest: Path, key: str) -> bool:
    """True when ``dest`` exists and an earlier fetch wrote it (then it may be replaced)."""
    if not dest.exists() and not dest.is_symlink():
        return False
    if not dest.is_dir() or dest.is_symlink():
        raise InputError("destination exists and is not a folder", key=key, value=str(dest),
                         allowed="a new folder, or one an earlier `epcontrol data fetch` wrote")
    if (dest / MARKER).is_file():
        return True
    if not any(dest.iterdir()):
        return False
    raise InputError("destination folder exists and was not written by epcontrol data fetch; "
                     "nothing was changed", key=key, value=str(dest),
                     allowed="a new folder (--dest DIR), or one an earlier fetch wrote")


def _download(url: str, sha256: str, target: Path, shown: str) -> None:
    """Copy one file to ``target`` and check its sha256 (a mismatch: InputError naming ``shown``)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    if "://" not in url:
        try:
            shutil.copyfile(url, target)
        except OSError as e:
            raise InputError(f"cannot read {url} ({e.strerror or e})", key="--mirror") from None
    else:
        import pooch
        import requests

        pooch.get_logger().setLevel("WARNING")
        try:
            pooch.retrieve(url, known_hash=None, fname=target.name, path=target.parent, progressbar=False,
                           downloader=pooch.HTTPDownloader(timeout=TIMEOUT_S, progressbar=False))
        except requests.exceptions.HTTPError as e:
            code = getattr(e.response, "status_code", "?")
            raise InputError(f"download failed: HTTP {code} for {url}") from None
        except requests.exceptions.RequestException as e:
            raise _NetworkError(f"cannot reach {url} ({type(e).__name__})") from None
        except OSError as e:
            raise InputError(f"cannot write {target} ({e.strerror or e})", key="--dest") from None
    got = sha256_of(target)
    if got != sha256:
        raise InputError(f"checksum mismatch for {shown} (downloaded from {url}): sha256 {got[:16]}..., expected "
                         f"{sha256[:16]}...; nothing was written")


class _NetworkError(InputError):
    """The mirror could not be reached (the message adds the manual steps)."""


def fetch(dataset: str, dest=None, *, mirror=None, log=None) -> Path:
    """Download ``dataset`` into ``dest`` (default :func:`default_destination`) and return it.

    Every file is checked against its sha256 before anything is derived; the folder appears
    only once complete (a temporary folder beside ``dest``, renamed).  ``log``: a callable
    taking one progress line (None: quiet).
    """
    from .data_derive import derive_tongue
    from .data_derive_badin import derive_badin

    if dataset not in SOURCES:
        raise InputError("unknown data set", key="DATASET", value=dataset, allowed=", ".join(sorted(SOURCES)))
    key = "--dest"
    dest = Path(dest).expanduser() if dest is not None else default_destination(dataset)
    dest = dest.absolute()
    base = _mirror(mirror)
    replace = _check_destination(dest, key)
    say = log or (lambda _line: None)
    created = [p for p in reversed(dest.parents) if not p.exists()]
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.fetch-", dir=dest.parent))
    except OSError as e:
        raise InputError(f"cannot create a folder beside the destination ({e.strerror or e})", key=key,
                         value=str(dest)) from None
    try:
        sources = tmp / ".sources"
        files = {}
        for i, s in enumerate(SOURCES[dataset], 1):
            shown = s.local or s.upstream
            say(f"{i}/{len(SOURCES[dataset])} {shown}")
            target = tmp / s.local if s.local else sources / s.upstream
            try:
                _download(file_url(base, s.upstream), s.sha256, target, shown)
            except _NetworkError as e:
                raise InputError(f"{e.message}; {_manual_steps(dataset)}") from None
            files[s.upstream] = target
        say("deriving the derived files")
        derived = {"tongue": derive_tongue, "badinface": derive_badin}[dataset](tmp, files)
        shutil.rmtree(sources, ignore_errors=True)
        (tmp / MARKER).write_text(json.dumps({
            "dataset": dataset, "repository": REPOSITORY, "commit": COMMIT, "mirror": base,
            "copied": {s.local: s.sha256 for s in SOURCES[dataset] if s.local},
            "derived": sorted(derived)}, indent=1) + "\n", encoding="utf-8")
        if replace:
            old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.old-", dir=dest.parent))
            os.replace(dest, old / dest.name)
            try:
                os.replace(tmp, dest)
            except OSError:
                os.replace(old / dest.name, dest)  # the earlier fetch back in place
                raise
            finally:
                shutil.rmtree(old, ignore_errors=True)
        else:
            if dest.exists():
                dest.rmdir()  # an empty folder (checked above)
            os.replace(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        for p in reversed(created):
            try:
                p.rmdir()
            except OSError:
                break
        raise
    return dest
