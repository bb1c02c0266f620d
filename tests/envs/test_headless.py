"""Every registered env passes ``check_env(env.unwrapped)`` with no flags on a headless machine
(DISPLAY / WAYLAND_DISPLAY unset): "human" draws off-screen after one warning; and the tongue's
frame: readable size and ticks, oriented like the ``tongue_vcv`` figure (x posterior to the right)."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import epcontrol  # noqa: F401  (registers the envs)
from epcontrol.data import find_data_dir
from epcontrol.envs import ENV_IDS, render

TONGUE = find_data_dir("tongue")
NO_TONGUE = TONGUE is None or not (TONGUE / "mesh").is_dir()
SKIP_TONGUE = pytest.mark.skipif(NO_TONGUE, reason="the tongue data package (../shared/data/tongue or "
                                 "$EPCONTROL_TONGUE_DIR) is not available")
#: cheap settings per env (the check is about the API, not the physics)
FAST = {"epcontrol/MusclePair-v0": dict(dt=0.005, frame_skip=2),
        "epcontrol/LipProtrusion-v0": dict(dt=0.005, frame_skip=2),
        "epcontrol/Tongue-v0": {}}


@pytest.fixture
def headless(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(render.sys, "platform", "linux")


def _tongue_targets():
    from epcontrol.models.tongue import LANDMARKS, load_tongue

    g = load_tongue(TONGUE)
    rest = g.mesh.points[[g.landmarks[n] for n in LANDMARKS]]
    return g, {"up": rest + [0.0, 0.0, 0.003]}


def _make(env_id, **kw):
    if env_id == "epcontrol/Tongue-v0":
        g, targets = _tongue_targets()
        kw = dict(geometry=g, targets=targets, **kw)
    return gym.make(env_id, **FAST[env_id], **kw)


def test_the_table_covers_every_registered_env():
    assert sorted(FAST) == sorted(ENV_IDS)


@pytest.mark.parametrize("env_id", [pytest.param(e, marks=SKIP_TONGUE) if "Tongue" in e else e for e in ENV_IDS])
def test_check_env_passes_headless_with_no_flags(env_id, headless):
    env = _make(env_id)
    assert "human" in env.unwrapped.metadata["render_modes"]
    # check_env makes one env per declared render mode from env.spec, whose kwargs hold ours
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    headless_warnings = [w for w in caught if issubclass(w.category, render.HeadlessRenderWarning)]
    assert len(headless_warnings) == 1, [str(w.message) for w in caught]  # the human env fell back, once
    env.close()


@SKIP_TONGUE
def test_tongue_frame_is_readable_and_oriented_like_the_protocol_figure():
    env = _make("epcontrol/Tongue-v0", render_mode="rgb_array")
    env.reset(seed=0, options={"target": "up"})
    img = env.render()
    assert img.shape == render.FRAME_SHAPE["tongue"] and img.dtype == np.uint8
    assert img.shape[0] >= 400 and img.shape[1] >= 640
    u = env.unwrapped
    ax = u._renderer.fig.axes[0]
    assert not ax.xaxis_inverted() and not ax.yaxis_inverted()
    assert "posterior →" in ax.get_xlabel() and "mm" in ax.get_xlabel() and "mm" in ax.get_ylabel()
    assert min(t.get_fontsize() for t in ax.get_xticklabels() + ax.get_yticklabels()) >= 8
    # the tip (anterior, smallest x) is drawn left of the root: face on the left
    g = u.geometry
    tip, root = (g.mesh.points[g.landmarks[n]] * 1e3 for n in ("tip", "root"))
    px = ax.transData.transform([[tip[0], tip[2]], [root[0], root[2]]])[:, 0]
    assert px[0] < px[1]
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20  # something was drawn
    env.close()
