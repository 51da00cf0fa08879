"""Synthetic, learnable labelled episode files and a tiny TrainConfig for the train tests.

Each episode: the right gripper slides 0.2 m along +y over ``T`` frames with an
episode-specific height wobble; the action is the next state. The top image shows a bright
square whose column encodes progress, the tactile image a blob whose row encodes the
wobble; labels are the blob pixel, progress as completion and the eq. 4 centre weight.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vitac.runtime.episode import EpisodeMeta, EpisodeWriter, Labels, write_labels
from vitac.runtime.spaces import cartesian_vector, joint_vector
from vitac.train.configuration import TrainConfig, preset

IMAGE = 64


def _frames(t: int, n: int, phase: float) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    s = t / max(n - 1, 1)
    top = np.full((IMAGE, IMAGE, 3), 20, np.uint8)
    c = int(4 + s * (IMAGE - 16))
    top[24:36, c:c + 12] = (230, 200, 90)
    tactile = np.full((IMAGE, IMAGE, 3), 60, np.uint8)
    u, v = IMAGE / 2 + 6 * np.sin(phase + 3 * s), IMAGE / 2 + 10 * np.sin(phase)
    yy, xx = np.mgrid[0:IMAGE, 0:IMAGE]
    blob = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / 30.0)
    tactile = np.clip(tactile + 180 * blob[..., None], 0, 255).astype(np.uint8)
    return top, tactile, (float(u), float(v))


def write_episode(path: Path, n: int = 40, seed: int = 0) -> Path:
    """One labelled synthetic episode of ``n`` frames at ``path``."""
    rng = np.random.default_rng(seed)
    phase = float(rng.uniform(-1.0, 1.0))
    meta = EpisodeMeta(sim=True, object="synthetic", object_kind="1d", notes="train test fixture")
    states, joints, uvs = [], [], []
    for t in range(n + 1):
        s = t / max(n - 1, 1)
        left = [0.40, 0.20, 0.20, 1.0, 0.0, 0.0, 0.0]
        ang = 0.1 * np.sin(phase + s)
        right = [0.40, -0.10 + 0.2 * s, 0.20 + 0.01 * np.sin(phase + 4 * s),
                 np.cos(ang / 2), 0.0, 0.0, np.sin(ang / 2)]
        states.append(cartesian_vector(np.array(left + right), np.array([0.010, 0.005 + 0.002 * s])))
        joints.append(joint_vector(np.linspace(-0.5, 0.5, 14) * (1 + 0.2 * s) + phase * 0.1,
                                   np.array([0.010, 0.005 + 0.002 * s])))
    with EpisodeWriter(path, meta) as w:
        for t in range(n):
            top, tactile, uv = _frames(t, n, phase)
            uvs.append(uv)
            st, nx = states[t], states[t + 1]
            w.append(top=top, tactile=tactile, ee_pose=st[:14], joint_positions=joints[t][:14], gripper=st[14:],
                     qpos=st, action=nx, action_cartesian=nx, action_joint=joints[t + 1])
    uv = np.array(uvs)
    centre = np.array([IMAGE / 2, IMAGE / 2])
    weight = np.exp(-np.linalg.norm(uv - centre, axis=1) / np.linalg.norm(centre))
    write_labels(path, Labels(contact_uv=uv, completion=np.linspace(0.0, 1.0, n), centre_weight=weight))
    return path


def write_dataset(directory: Path, n_episodes: int = 4, n_frames: int = 40, seed: int = 0) -> Path:
    """``n_episodes`` synthetic episodes in ``directory`` (created); returns it."""
    directory.mkdir(parents=True, exist_ok=True)
    for i in range(n_episodes):
        write_episode(directory / f"episode_{i:03d}.hdf5", n_frames, seed + i)
    return directory


def tiny_config(**overrides) -> TrainConfig:
    """A TrainConfig small enough for a CPU test in seconds (32² images, d_model 32)."""
    base = {
        "policy.top_size": (32, 32), "policy.tactile_size": (32, 32), "policy.chunk_size": 8,
        "policy.d_model": 32, "policy.n_heads": 2, "policy.dim_feedforward": 64, "policy.n_encoder_layers": 1,
        "policy.n_decoder_layers": 1, "policy.n_vae_encoder_layers": 1, "policy.latent_dim": 8,
        "policy.backbone_width": 8, "policy.dropout": 0.0,
        "data.samples_per_episode": 2, "epochs": 2, "batch_size": 4, "precision": "fp32", "num_threads": 1,
    }
    base.update(overrides)
    return preset("small", base)


@pytest.fixture(scope="session")
def synthetic_data(tmp_path_factory) -> Path:
    """Four labelled synthetic episodes of 40 frames (written once per session)."""
    return write_dataset(tmp_path_factory.mktemp("train_data"), n_episodes=4, n_frames=40)
