"""Open-loop replay: run a policy on a recorded episode's frames and measure it against the recording.

The check that catches preprocessing skew before a robot moves: for every ``every``-th
frame ``t`` the recorded state ``qpos[t]`` and the recorded ``top``/``tactile`` images, put
through the model's own preprocessing, are fed to the policy; its chunk ``â_{t:t+k}`` is
compared with the recorded actions ``a_{t:t+k}`` and its completion ``Î_{t:t+k}`` with the
episode's completion labels (paper eq. 8), where they exist. For an episode recorded by
the controller with this same model, the recorded predictions are reproduced too: any
difference there is skew between the run and the replay (a preprocessing or model change).

Errors (cartesian space): TCP position [m] and orientation (geodesic angle) [rad] per arm,
gripper [m]; joint space: joints [rad], gripper [m].
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from vitac.runtime.errors import InputError
from vitac.runtime.policy_base import Policy
from vitac.runtime.transforms import canonical_quaternion, quaternion_angle_between

__all__ = ["ReplayReport", "replay_episode"]


@dataclasses.dataclass
class ReplayReport:
    """Errors of a policy replayed open loop on one episode.

    Attributes:
        episode: the file.
        frames: frames inferred on.
        state_space: of the policy.
        errors: name -> {mean, p90, max, n} (units in the name).
        reproduction: name -> {mean, max} against the recorded predictions (None when absent).
    """

    episode: str
    frames: int
    state_space: str
    errors: dict[str, dict[str, float]]
    reproduction: dict[str, dict[str, float]] | None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_table(self) -> str:
        lines = [f"replay of {self.episode}: {self.frames} frames, {self.state_space} space"]
        for name, e in self.errors.items():
            lines.append(f"  {name:<34} mean {e['mean']:.4g}  p90 {e['p90']:.4g}  max {e['max']:.4g}  (n={e['n']})")
        if self.reproduction:
            lines.append("  reproduction of the recorded predictions (0 = no skew):")
            for name, e in self.reproduction.items():
                lines.append(f"    {name:<32} mean {e['mean']:.4g}  max {e['max']:.4g}")
        return "\n".join(lines)


def _stats(x: np.ndarray) -> dict[str, float]:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": float("nan"), "p90": float("nan"), "max": float("nan"), "n": 0}
    return {"mean": float(x.mean()), "p90": float(np.percentile(x, 90)), "max": float(x.max()), "n": int(x.size)}


def replay_episode(episode, policy: Policy, every: int = 1, max_frames: int | None = None) -> ReplayReport:
    """Replay ``policy`` on ``episode`` (an opened :class:`~vitac.runtime.episode.Episode`).

    Args:
        episode: the recording.
        policy: the model (its ``preprocessing`` is applied to the recorded images, if it has one).
        every: infer on every ``every``-th frame.
        max_frames: at most this many inferences.

    Raises:
        InputError: the policy's state space differs from the episode's.
    """
    if policy.state_space != episode.meta.state_space:
        raise InputError("model state_space", f"the episode's {episode.meta.state_space!r}", repr(policy.state_space))
    pre = dict(getattr(policy, "preprocessing", None) or {})
    qpos, actions = np.asarray(episode.qpos, float), np.asarray(episode.action, float)
    n = len(episode)
    labels = getattr(episode, "labels", None)
    completion = None if labels is None else np.asarray(labels.completion, float)
    recorded = getattr(episode, "predictions", None) or {}
    # recorded step of each frame and the observation step of the chunk it executed
    can_reproduce = all(k in recorded for k in ("step", "chunk_index", "completion"))
    if can_reproduce:
        rec_step = np.asarray(recorded["step"], float)
        rec_chunk_step = rec_step - np.asarray(recorded["chunk_index"], float)
    idx = list(range(0, n, max(1, int(every))))
    if max_frames is not None:
        idx = idx[:max_frames]
    acc: dict[str, list[np.ndarray]] = {}
    repro: dict[str, list[float]] = {}

    def add(name: str, v) -> None:
        acc.setdefault(name, []).append(np.atleast_1d(np.asarray(v, float)))

    for t in idx:
        top, tactile = (pre[cam].episode_image(lambda i, cam=cam: episode.image(cam, i), t) if cam in pre
                        else episode.image(cam, t) for cam in ("top", "tactile"))
        out = policy.predict(qpos[t].astype(np.float32), top, tactile)
        a_hat, c_hat = np.asarray(out.actions, float), np.asarray(out.completion, float)
        k = min(len(a_hat), n - t)
        a_ref = actions[t:t + k]
        if policy.state_space == "cartesian":
            for i, arm in enumerate(("left", "right")):
                o = 7 * i
                add(f"{arm}_position_first_m", np.linalg.norm(a_hat[0, o:o + 3] - a_ref[0, o:o + 3]))
                add(f"{arm}_position_chunk_m", np.linalg.norm(a_hat[:k, o:o + 3] - a_ref[:, o:o + 3], axis=1))
                q_hat = canonical_quaternion(a_hat[:k, o + 3:o + 7])
                q_ref = canonical_quaternion(a_ref[:, o + 3:o + 7])
                add(f"{arm}_rotation_chunk_rad", quaternion_angle_between(q_hat, q_ref))
        else:
            add("joints_first_rad", np.abs(a_hat[0, :14] - a_ref[0, :14]).max())
            add("joints_chunk_rad", np.abs(a_hat[:k, :14] - a_ref[:, :14]).max(axis=1))
        add("gripper_chunk_m", np.abs(a_hat[:k, 14:16] - a_ref[:, 14:16]).max(axis=1))
        if completion is not None:
            add("completion_chunk_abs", np.abs(c_hat[:k] - completion[t:t + k]))
        if can_reproduce and np.isfinite(rec_step[t]):
            # frames u that executed a chunk observed at this frame's step: the run's Î_u is
            # this replay's Î at index step_u - step_t
            for u in np.flatnonzero(rec_chunk_step == rec_step[t]):
                j = int(rec_step[u] - rec_step[t])
                if 0 <= j < len(c_hat) and np.isfinite(recorded["completion"][u]):
                    repro.setdefault("completion_abs", []).append(abs(float(c_hat[j]) - float(recorded["completion"][u])))
    errors = {name: _stats(np.concatenate(v)) for name, v in acc.items()}
    reproduction = None
    if repro:
        reproduction = {name: {"mean": float(np.mean(v)), "max": float(np.max(v))} for name, v in repro.items()}
    return ReplayReport(str(episode.path), len(idx), policy.state_space, errors, reproduction)
