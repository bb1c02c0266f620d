"""Rendering of the task envs: frames of the declared shape and dtype, the fibre stress
they colour, the human mode without a display, RecordVideo when its video backend is there."""

import importlib.util

import gymnasium as gym
import numpy as np
import pytest

import epcontrol  # noqa: F401  (registers the envs)
from epcontrol.envs import render

FAST = dict(dt=0.005, frame_skip=2)


def pair(**kw):
    return gym.make("epcontrol/MusclePair-v0", action_mode="lambda", **{**FAST, **kw})


def test_pair_frames_have_the_declared_shape_dtype_and_fps():
    env = pair(render_mode="rgb_array")
    u = env.unwrapped
    assert u.metadata["render_modes"] == ["rgb_array", "human"]
    assert u.metadata["render_fps"] == pytest.approx(1.0 / u.control_dt)
    env.reset(seed=0)
    first = env.render()
    for _ in range(3):
        env.step(np.array([0.07, 0.095]))
    img = env.render()
    for f in (first, img):
        assert f.shape == render.FRAME_SHAPE["pair"] and f.dtype == np.uint8
    assert img.std() > 0 and np.any(first != img)  # drawn, and it moved
    env.close()
    env = pair()
    env.reset(seed=0)
    assert env.render() is None


def test_fibre_stress_is_f_sigma_f_and_tension_where_the_muscle_contracts():
    env = pair()
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.array([0.07, 0.1]))  # agonist active (λ < L0), antagonist relaxed
    body = env.unwrapped.model.body
    s = render.cell_fibre_stress(body)
    # the definition, one quadrature point at a time: σ = F S Fᵀ / J, f = F a₀ / |F a₀|
    F, S, a0, g = body.deformation_gradient()[0], body.stresses()[0], body.fibres_qp[0], body.geometry[0]
    for c in (0, len(s) - 1):
        vals = []
        for q in range(F.shape[1]):
            sig = F[c, q] @ S[c, q] @ F[c, q].T / np.linalg.det(F[c, q])
            f = F[c, q] @ a0[c, q]
            f /= np.linalg.norm(f)
            vals.append(f @ sig @ f)
        assert s[c] == pytest.approx(np.average(vals, weights=g.dV[c]), rel=1e-12)
    ag = np.asarray(body.mesh.cell_sets["agonist"])
    assert np.all(s[ag] > 0.0)  # the active agonist pulls


def test_rgb_array_passes_gymnasiums_render_checker():
    from gymnasium.utils.passive_env_checker import env_render_passive_checker

    for env in (pair(render_mode="rgb_array"), gym.make("epcontrol/LipProtrusion-v0", render_mode="rgb_array")):
        env.reset(seed=0)
        env_render_passive_checker(env.unwrapped)
        env.close()


def test_lip_frames_have_the_declared_shape_and_dtype():
    env = gym.make("epcontrol/LipProtrusion-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(env.action_space.low)
    img = env.render()
    assert img.shape == render.FRAME_SHAPE["lips"] and img.dtype == np.uint8 and img.std() > 0
    assert env.unwrapped.metadata["render_fps"] == pytest.approx(1.0 / env.unwrapped.control_dt)
    env.close()


def test_vector_env_renders_one_frame_per_env():
    envs = gym.make_vec("epcontrol/MusclePair-v0", num_envs=2, vectorization_mode="vector_entry_point",
                        render_mode="rgb_array", **FAST)
    envs.reset(seed=0)
    frames = envs.render()
    assert len(frames) == 2 and all(f.shape == render.FRAME_SHAPE["pair"] for f in frames)
    envs.close()


def test_human_mode_without_a_display_warns_once_and_draws_off_screen(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(render.sys, "platform", "linux")
    env = pair(render_mode="human")
    env.reset(seed=0)
    with pytest.warns(render.HeadlessRenderWarning, match="no display") as caught:
        assert env.render() is None
        env.step(np.array([0.07, 0.095]))
        assert env.render() is None
    assert len([w for w in caught if w.category is render.HeadlessRenderWarning]) == 1
    r = env.unwrapped._renderer
    assert r.window is False and r.fig.canvas.get_width_height() == render.FRAME_SHAPE["pair"][1::-1]
    env.close()


def test_human_mode_with_an_off_screen_backend_warns_too(monkeypatch):
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr(render.sys, "platform", "linux")
    import matplotlib

    monkeypatch.setattr(matplotlib, "get_backend", lambda: "agg")
    env = pair(render_mode="human")
    env.reset(seed=0)
    with pytest.warns(render.HeadlessRenderWarning, match="'agg' draws no window"):
        assert env.render() is None
    env.close()


@pytest.mark.skipif(importlib.util.find_spec("moviepy") is None, reason="RecordVideo needs moviepy (imageio-ffmpeg)")
def test_record_video_writes_the_episode(tmp_path):
    import imageio.v3 as iio

    env = gym.wrappers.RecordVideo(pair(render_mode="rgb_array", max_episode_steps=4), str(tmp_path),
                                   episode_trigger=lambda e: True)
    env.reset(seed=0)
    for _ in range(4):
        *_, truncated, _ = env.step(np.array([0.07, 0.095]))
    assert truncated
    env.close()
    (video,) = tmp_path.glob("*.mp4")
    frames = iio.imread(video, plugin="pyav") if importlib.util.find_spec("av") else iio.imread(video)
    assert frames.shape[1:] == render.FRAME_SHAPE["pair"] and len(frames) == 5  # reset + 4 steps
