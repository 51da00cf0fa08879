"""Training samples from episode files: a random start per episode per pass, as ACT (paper V-A).

A sample at start frame ``t`` of an episode of ``T`` frames is::

    state          (16,)     float32  normalised state s_t
    actions        (k, 16)   float32  normalised a_t … a_{t+k-1}; zeros past the end
    action_is_pad  (k,)      bool     True where t + j >= T
    centre_weight  (k,)      float32  w_{t+j+shift} (eq. 4; the last frame's past the end)
    completion     (k,)      float32  I_{t+j} (eq. 8; the episode's last value past the end)
    top, tactile   (H, W, 3) uint8    preprocessed frames at t (runtime's ImagePreprocessing);
                                      with ``start_frame``, (H, 2W, 3): frame t | frame 0

Images stay uint8 HWC: a batch ``(B, H, W, 3)`` permuted to ``(B, 3, H, W)`` *is* the
channels-last layout the convolutions want, and scaling/jitter/ImageNet normalisation
happen batched on the training device (:mod:`.augment`).

State and action come in the policy's state space: the episode's ``qpos``/``action`` when
the spaces agree; otherwise (the joint-space ablation on cartesian data, or the reverse)
the state is rebuilt from ``joint_positions``/``ee_pose`` + ``gripper`` and the action is
the leader's raw command in that space (``action_joint``/``action_cartesian``).
"""
from __future__ import annotations

import dataclasses
import hashlib
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vitac.runtime.episode import Episode, list_episodes
from vitac.runtime.errors import ConfigError, EpisodeError
from vitac.runtime.spaces import cartesian_vector, joint_vector
from vitac.train.normalisation import NormalisationStats

__all__ = ["ChunkDataset", "EpisodeArrays", "dataset_fingerprint", "load_episode", "split_episodes"]

log = logging.getLogger(__name__)


def _preprocessor(spec: dict[str, Any]):  # noqa: ANN202 - ImagePreprocessing
    from vitac.runtime.config import build_config
    from vitac.runtime.preprocessing import ImagePreprocessing

    return build_config(ImagePreprocessing, dict(spec))


@dataclasses.dataclass
class EpisodeArrays:
    """One episode's training arrays (raw units), images cached when asked.

    Attributes:
        path: the file. state, action: (T, 16) float32 in the policy's state space.
        centre_weight, completion: (T,) float32 labels.
        images: camera -> (T, H, W, 3) uint8 preprocessed frames, or None (read on demand).
        fps: the episode's frame rate [Hz] (``DataConfig.start_window_s`` counts in frames of it).
    """

    path: Path
    state: np.ndarray
    action: np.ndarray
    centre_weight: np.ndarray
    completion: np.ndarray
    images: dict[str, np.ndarray] | None
    fps: float = 30.0

    def __len__(self) -> int:
        return int(self.state.shape[0])


def _state_action(ep: Episode, state_space: str) -> tuple[np.ndarray, np.ndarray]:
    if ep.meta.state_space == state_space:
        return ep.qpos, ep.action
    if state_space == "joint":
        if ep.action_joint is None:
            raise EpisodeError(ep.path, "the joint-space policy needs /action_raw/joint (the leader's joint "
                               "commands); this cartesian episode has none")
        return joint_vector(ep.joint_positions, ep.gripper), ep.action_joint
    if ep.action_cartesian is None:
        raise EpisodeError(ep.path, "the cartesian policy needs /action_raw/cartesian; this joint episode has none")
    return cartesian_vector(ep.ee_pose, ep.gripper), cartesian_vector(ep.action_cartesian[:, :14],
                                                                      ep.action_cartesian[:, 14:])


def load_episode(path: str | Path, state_space: str, preprocessing: dict[str, dict[str, Any]],
                 cameras: Sequence[str], cache_images: bool) -> EpisodeArrays:
    """Read one labelled episode file into :class:`EpisodeArrays`.

    Args:
        path: the episode file.
        state_space: the policy's state space.
        preprocessing: camera -> ImagePreprocessing dict.
        cameras: cameras the policy reads (ablated ones are not decoded).
        cache_images: decode and preprocess every frame now and keep them.

    Raises:
        EpisodeError: unreadable, unlabelled, empty, or lacking the actions of ``state_space``.
    """
    with Episode.open(path) as ep:
        if len(ep) == 0:
            raise EpisodeError(path, "has no frames")
        if ep.labels is None:
            raise EpisodeError(path, "has no /labels: run `vitac label` on it before training")
        state, action = _state_action(ep, state_space)
        images = None
        if cache_images:
            images = {}
            for cam in cameras:
                prep = _preprocessor(preprocessing[cam])
                frames = [prep.apply(ep.image(cam, i)) for i in range(len(ep))]
                images[cam] = np.ascontiguousarray(np.stack(frames))
        return EpisodeArrays(Path(path), np.asarray(state, np.float32), np.asarray(action, np.float32),
                             np.asarray(ep.labels.centre_weight, np.float32),
                             np.asarray(ep.labels.completion, np.float32), images, float(ep.meta.fps))


def split_episodes(paths: Sequence[Path], val_fraction: float, seed: int) -> tuple[list[Path], list[Path]]:
    """Split episode files into (train, val) by episode, reproducibly for a seed.

    ``round(val_fraction · n)`` episodes (at least one when ``val_fraction > 0`` and n ≥ 2)
    go to validation; with a single episode there is no validation split.
    """
    paths = sorted(Path(p) for p in paths)
    n = len(paths)
    n_val = 0 if val_fraction <= 0 or n < 2 else min(n - 1, max(1, round(val_fraction * n)))
    order = np.random.default_rng(seed).permutation(n)
    val = sorted(paths[i] for i in order[:n_val])
    train = sorted(paths[i] for i in order[n_val:])
    return train, val


def dataset_fingerprint(episodes: Sequence[EpisodeArrays]) -> str:
    """sha256 over file names and the state, action and label arrays (not the images)."""
    h = hashlib.sha256()
    for e in sorted(episodes, key=lambda e: e.path.name):
        h.update(e.path.name.encode())
        for a in (e.state, e.action, e.centre_weight, e.completion):
            h.update(np.ascontiguousarray(a).tobytes())
    return "sha256:" + h.hexdigest()


def find_episodes(directory: str | Path) -> list[Path]:
    """Episode files of a data directory.

    Raises:
        ConfigError: the directory has none.
    """
    paths = list_episodes(directory)
    if not paths:
        raise ConfigError("data", str(directory), "no episode files (*.hdf5) in the directory")
    return paths


class ChunkDataset(torch.utils.data.Dataset):
    """``len = n_episodes · samples_per_episode``; item ``i`` is a random start in episode ``i // spe``.

    Args:
        episodes: the split's episodes.
        stats: normalisation statistics (of the training split).
        chunk_size: ``k``.
        preprocessing: camera -> ImagePreprocessing dict (for episodes not cached).
        cameras: cameras to return (an ablated camera gives a 1×1 black placeholder).
        samples_per_episode: starts per episode per pass.
        centre_weight_shift: ``w`` index shift (LossConfig).
        fixed_seed: None = fresh random starts every pass (training); an int = the same
            starts every pass (validation, so the best checkpoint compares like with like).
        start_share: with fresh starts, the probability that a start is drawn uniformly from
            the episode's first ``start_window_s`` seconds instead of from all of it (0 = ACT's
            uniform starts). The window then holds ``p + (1 - p)·W/T`` of the samples, for
            ``p`` = start_share, ``W`` window frames and ``T`` episode frames. Fixed starts
            (validation) stay uniform.
        start_window_s: that window [s], in frames of each episode's ``fps``.
    """

    def __init__(self, episodes: Sequence[EpisodeArrays], stats: NormalisationStats, chunk_size: int,
                 preprocessing: dict[str, dict[str, Any]], cameras: Sequence[str], samples_per_episode: int = 1,
                 centre_weight_shift: int = 0, fixed_seed: int | None = None, start_share: float = 0.0,
                 start_window_s: float = 1.0):
        self.episodes = list(episodes)
        self.stats, self.k = stats, int(chunk_size)
        self.preprocessing, self.cameras = preprocessing, tuple(cameras)
        self.spe, self.shift = int(samples_per_episode), int(centre_weight_shift)
        if not 0.0 <= start_share < 1.0:
            raise ConfigError("data.start_share", start_share, "a share in [0, 1)")
        if start_window_s <= 0:
            raise ConfigError("data.start_window_s", start_window_s, "a window > 0 s")
        self.start_share = float(start_share)
        self._windows = [max(1, min(len(e), round(start_window_s * e.fps))) for e in self.episodes]
        self.fixed_starts = None
        if fixed_seed is not None:
            rng = np.random.default_rng(fixed_seed)
            self.fixed_starts = [int(rng.integers(0, len(self.episodes[i // self.spe]))) for i in range(len(self))]
        self._norm = [(stats.normalise_state(e.state), stats.normalise_action(e.action)) for e in self.episodes]
        self._sizes = {cam: tuple(_preprocessor(preprocessing[cam]).size) for cam in self.cameras}
        self._start_frame = {cam: cam in self.cameras and bool(preprocessing[cam].get("start_frame"))
                             for cam in ("top", "tactile")}
        self._open: dict[Path, Any] = {}
        self._preps: dict[str, Any] = {}

    def __len__(self) -> int:
        return len(self.episodes) * self.spe

    def _random_start(self, episode: int) -> int:
        """A fresh start: from the first window with probability ``start_share``, else uniform."""
        if self.start_share > 0 and float(torch.rand(())) < self.start_share:
            return int(torch.randint(0, self._windows[episode], ()).item())
        return int(torch.randint(0, len(self.episodes[episode]), ()).item())

    def _image(self, e: EpisodeArrays, cam: str, t: int) -> np.ndarray:
        if e.images is not None and cam in e.images:
            return e.images[cam][t]
        if e.path not in self._open:  # one handle per process (DataLoader workers open their own)
            self._open[e.path] = Episode.open(e.path)
        return self._prep(cam).apply(self._open[e.path].image(cam, t))

    def _prep(self, cam: str):  # noqa: ANN202 - ImagePreprocessing
        if cam not in self._preps:
            self._preps[cam] = _preprocessor(self.preprocessing[cam])
        return self._preps[cam]

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        e = self.episodes[i // self.spe]
        n = len(e)
        t = self.fixed_starts[i] if self.fixed_starts is not None else self._random_start(i // self.spe)
        state, action = self._norm[i // self.spe]
        idx = np.arange(t, t + self.k)
        valid = idx < n
        clipped = np.minimum(idx, n - 1)
        actions = np.where(valid[:, None], action[clipped], 0.0).astype(np.float32)
        w = e.centre_weight[np.minimum(idx + self.shift, n - 1)]
        sample = {
            "state": torch.from_numpy(state[t].copy()),
            "actions": torch.from_numpy(actions),
            "action_is_pad": torch.from_numpy(~valid),
            "centre_weight": torch.from_numpy(w.astype(np.float32)),
            "completion": torch.from_numpy(e.completion[clipped].astype(np.float32)),
        }
        for cam in ("top", "tactile"):
            if cam in self.cameras:
                image = self._image(e, cam, t)
                if self._start_frame[cam]:  # frame 0 is where the run began (ImagePreprocessing.network_image)
                    image = self._prep(cam).network_image(image, self._image(e, cam, 0))
                sample[cam] = torch.from_numpy(np.ascontiguousarray(image))
            else:
                sample[cam] = torch.zeros(1, 1, 3, dtype=torch.uint8)
        return sample
