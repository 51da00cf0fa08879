"""The scripted tactile-servo expert: a simulated teleoperator that traces with imperfection.

In the spirit of She et al.'s cable-following controller (IJRR 2021) and of the paper's
teleoperation (section IV-A), at the policy rate (30 Hz) the expert:

1. extracts the contact from the *rendered* tactile image with the project's
   :class:`~vitac.runtime.contact.ContactExtractor` (pixels only, never the simulator's
   offset) and converts it to the pad frame with the paper's eq. 6;
2. uses the contact seen ``reaction_delay`` frames ago (a human's reaction time);
3. moves the right TCP away from the fixed point ``p_0`` along the object's direction as
   the tactile ellipse shows it (its major axis, paper section IV-C), at the episode's mean
   speed (drawn from ``speed_mps``, 40-90 mm/s) with slow random modulation of
   ``± speed_modulation``; the commanded speed never exceeds
   :data:`~vitac.runtime.sim.expert_config.MAX_TCP_SPEED_MPS`
   = 0.4 m/s, the paper's limit (section IV-A);
4. corrects the contact offset across the object (pad ``v``, towards the finger opening)
   with a PID law outside a dead band, ``v_lat = k_p dz(e_v) + k_d de_v/dt + k_i int dz(e_v) dt``
   (``k_i = 0`` on the geometric engine; on the MuJoCo engine the hanging tail drags the rod
   toward the fingertips at a steady fraction of the slide speed, which a human learns to
   lead: the integral, clipped to the lateral speed limit), and the
   object's tilt in the pad with a yaw rate about the pad normal,
   ``omega = k_yaw dz(theta)`` (``dz`` the dead-zone function); both saturated;
5. keeps the right TCP at or above ``min_tcp_height_m`` (on that floor it goes on along the
   floor at the tracing speed: a stall there left the MuJoCo hems at a quarter of the
   commanded speed) and its total yaw within
   ``max_yaw_deviation_rad`` of the start when set (the MuJoCo engine's: the centring would
   otherwise follow a sagging object into the table, and a pad yawed far from upright turns
   the lateral correction toward the other arm);
6. adds human-like lateral noise (an Ornstein-Uhlenbeck velocity across the object, and a
   small yaw jitter). Gains, dead band, noise level, delays and speed are drawn per episode
   (an operator's "skill" of the day), so demonstrations are good but not ideal — offsets of
   a few mm that are corrected late: the situation the paper's centre loss (eqs. 4-5) is
   meant for;
7. stops at the end like a teleoperator who watches the top view: it reads the simulator's
   ground truth of the contact's arc position (the "human's eyes"), delayed by
   ``stop_delay`` frames and anticipating its own delay at the current speed, and stops at a
   randomised margin inside the final 5 % of the length (paper IV-D's success region). Only
   this stopping decision, and the completion estimate it reports, use ground truth;
   centring and the tracing direction use only the rendered tactile image.

The left arm (holding ``p_0``) is held still and the grippers keep their commanded openings.

:class:`TactileServoExpert` is the controller and :class:`ExpertCommand` its decision; its
parameters are :class:`~vitac.runtime.sim.expert_config.ExpertConfig`, and
:class:`~vitac.runtime.sim.expert_policy.ExpertPolicy` puts it behind the
:class:`~vitac.runtime.policy_base.Policy` interface (a chunk extrapolated from the current
command) so the tracing controller can run it closed-loop like a learned model.
"""
from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from vitac.runtime.contact import Contact, ContactExtractor
from vitac.runtime.errors import InputError, describe_array
from vitac.runtime.sim.expert_config import MAX_TCP_SPEED_MPS, ExpertConfig
from vitac.runtime.spaces import cartesian_vector
from vitac.runtime.tactile import TactilePad
from vitac.runtime.transforms import matrix_to_pose, rotation_about_axis

__all__ = ["ExpertCommand", "TactileServoExpert"]


@dataclasses.dataclass(frozen=True)
class ExpertCommand:
    """One expert decision.

    Attributes:
        transform_tcp_to_world: arm -> (4, 4) commanded TCP pose.
        gripper: (2,) commanded openings [m] (left, right).
        action: (16,) the command as a cartesian vector (spaces layout).
        stopped: the expert has decided the trace is complete and holds still.
        contact: the contact extracted from this frame's tactile image (None = no contact).
        completion: the expert's completion estimate in [0, 1] (from the "eyes").
        velocity: (3,) commanded right-TCP linear velocity [m/s] in the world frame.
        yaw_rate: commanded yaw rate about the pad normal [rad/s].
    """

    transform_tcp_to_world: dict[str, np.ndarray]
    gripper: np.ndarray
    action: np.ndarray
    stopped: bool
    contact: Contact | None
    completion: float
    velocity: np.ndarray
    yaw_rate: float


class TactileServoExpert:
    """The scripted tactile-servo teleoperator (module docstring for the control law).

    Args:
        pad: the tactile pad imaged by the tactile camera (for eq. 6).
        transform_pad_to_tcp: (4, 4) pose of the right pad in the right TCP frame.
        config: :class:`ExpertConfig`.
        extractor: contact extractor (default: the project's with its default config).
    """

    def __init__(self, pad: TactilePad, transform_pad_to_tcp: np.ndarray, config: ExpertConfig | None = None,
                 extractor: ContactExtractor | None = None):
        self.pad = pad
        self.transform_pad_to_tcp = np.asarray(transform_pad_to_tcp, dtype=float)
        if self.transform_pad_to_tcp.shape != (4, 4):
            raise InputError("transform_pad_to_tcp", "(4, 4) transform", describe_array(self.transform_pad_to_tcp))
        self.config = config if config is not None else ExpertConfig()
        self.extractor = extractor if extractor is not None else ContactExtractor()
        self._started = False

    # ------------------------------------------------------------------ episode state
    def reset(self, seed: int, transform_tcp_to_world: dict[str, np.ndarray], gripper: np.ndarray,
              p0: np.ndarray, length_m: float) -> None:
        """Start an episode from the current TCP poses and sample the episode's imperfection.

        Args:
            seed: the episode's seed (speed profile, noise, delays, stop margin).
            transform_tcp_to_world: arm -> (4, 4) current TCP poses (the first targets).
            gripper: (2,) current openings [m].
            p0: (3,) the fixed (holding) point in the world [m].
            length_m: object length ``L`` from ``p_0`` to the free end [m].
        """
        c = self.config
        self.rng = np.random.default_rng(seed)
        dt = 1.0 / c.fps
        self.dt = dt
        self.targets = {arm: np.array(t, dtype=float) for arm, t in transform_tcp_to_world.items()}
        self.gripper = np.asarray(gripper, dtype=float).copy()
        self.p0 = np.asarray(p0, dtype=float).copy()
        self.length_m = float(length_m)
        self.reaction_delay_s = float(self.rng.uniform(*c.reaction_delay_s))
        self.stop_delay_s = float(self.rng.uniform(*c.stop_delay_s))
        self.stop_margin_m = float(self.rng.uniform(*c.stop_margin_fraction)) * self.length_m
        self.mean_speed = float(self.rng.uniform(*c.speed_mps))
        self.centre_gain = float(self.rng.uniform(*c.centre_gain_per_s))
        self.centre_deadband = float(self.rng.uniform(*c.centre_deadband_m))
        self.yaw_gain = float(self.rng.uniform(*c.yaw_gain_per_s))
        self.lateral_noise = float(self.rng.uniform(*c.lateral_noise_mps))
        # slow speed modulation: two random sinusoids, m(t) in [-1, 1]
        self._speed_freqs = self.rng.uniform(0.5, 1.5, 2) / c.speed_period_s
        self._speed_phases = self.rng.uniform(0.0, 2 * math.pi, 2)
        self._contacts: collections.deque = collections.deque()   # (time [s], (contact, pad) | None)
        self._eyes: collections.deque = collections.deque()       # (time [s], arc [m])
        self._t0: float | None = None
        self._t_last: float | None = None
        self._noise_v = 0.0
        self._prev_offset: float | None = None
        self._offset_integral = 0.0                               # int dz(e_v) dt [m s]
        self._yaw = 0.0                                           # yaw turned about the pad normal [rad]
        self.frame = 0
        self.stopped = False
        self.stop_time_s: float | None = None
        self.arc_at_stop: float | None = None
        self.speed = 0.0
        self.arc_estimate = 0.0
        self._started = True

    def parameters(self) -> dict:
        """The episode's sampled imperfection and the config (JSON-friendly, for the episode meta)."""
        return {"config": self.config.model_dump(mode="json"), "reaction_delay_s": self.reaction_delay_s,
                "stop_delay_s": self.stop_delay_s, "stop_margin_m": self.stop_margin_m,
                "mean_speed_mps": self.mean_speed, "centre_gain_per_s": self.centre_gain,
                "centre_deadband_m": self.centre_deadband, "yaw_gain_per_s": self.yaw_gain,
                "lateral_noise_mps": self.lateral_noise}

    # ------------------------------------------------------------------ control law
    def _speed_profile(self, t: float) -> float:
        c = self.config
        m = 0.5 * sum(math.sin(2 * math.pi * f * t + ph) for f, ph in zip(self._speed_freqs, self._speed_phases))
        speed = self.mean_speed * (1.0 + c.speed_modulation * m)
        if c.ramp_s > 0:
            speed *= min(1.0, t / c.ramp_s)
        return speed

    def _contact_in_pad(self, contact: Contact, pad: TactilePad) -> tuple[float, float]:
        """(offset across the object [m], tilt [rad]) of a contact in the pad frame (eq. 6)."""
        xyz = pad.pixel_to_pad(np.array([contact.u, contact.v]))
        return float(xyz[1]), float(contact.angle_rad)

    @staticmethod
    def _delayed(history: collections.deque, t: float, value, delay: float):
        """Append ``(t, value)``; return the newest value observed at least ``delay`` [s] ago (else the oldest)."""
        history.append((t, value))
        while len(history) >= 2 and history[1][0] <= t - delay + 1e-9:
            history.popleft()
        return history[0][1]

    @property
    def stop_arc_m(self) -> float:
        """Arc position [m] where the expert means to stop: ``L`` minus its stop margin."""
        return max(self.length_m - self.stop_margin_m, 1e-9)

    def step(self, tactile: np.ndarray, arc_true_m: float, time_s: float | None = None) -> ExpertCommand:
        """One decision (30 Hz) from this frame's rendered tactile image.

        Args:
            tactile: RGB uint8 (H, W, 3) tactile image covering the sensing region (any
                resolution: the pad is rescaled to it, its metric extent kept).
            arc_true_m: ground-truth arc position of the contact from ``p_0`` [m] — the
                "human's eyes" on the top view; used only to decide when to stop.
            time_s: the observation's time [s]; default: calls counted at ``fps``. Delays,
                the speed profile and the integration step use it.

        Raises:
            InputError: called before :meth:`reset`.
        """
        if not self._started:
            raise InputError("expert", "reset() before step()", "step() on a fresh expert")
        c = self.config
        now = self.frame * self.dt if time_s is None else float(time_s)
        self.frame += 1
        if self._t0 is None:
            self._t0 = now
        t = now - self._t0
        dt = self.dt if self._t_last is None else float(np.clip(now - self._t_last, 0.0, 0.5))
        self._t_last = now
        contact = self.extractor.extract(tactile)
        h, w = np.shape(tactile)[:2]
        pad = self.pad if (w, h) == (self.pad.image_width_px, self.pad.image_height_px) else self.pad.resized(w, h)
        seen = self._delayed(self._contacts, t, None if contact is None else (contact, pad), self.reaction_delay_s)
        arc_seen = self._delayed(self._eyes, t, float(arc_true_m), self.stop_delay_s)
        # what the operator believes now: the delayed view, anticipated at the current speed
        self.arc_estimate = arc_seen + self.speed * self.stop_delay_s
        right = self.targets["right"]
        r_tcp = right[:3, :3]
        r_pad = r_tcp @ self.transform_pad_to_tcp[:3, :3]
        u_axis, v_axis, normal = r_pad[:, 0], r_pad[:, 1], r_pad[:, 2]
        velocity = np.zeros(3)
        yaw_rate = 0.0
        if not self.stopped:
            if self.arc_estimate >= self.stop_arc_m:
                self.stopped, self.stop_time_s, self.arc_at_stop = True, t, float(arc_true_m)
        if not self.stopped:
            speed = self._speed_profile(t)
            if seen is None:
                speed *= c.no_contact_speed_factor
                direction = u_axis
                lateral = 0.0
                self._prev_offset = None
            else:
                offset, tilt = self._contact_in_pad(*seen)
                direction = math.cos(tilt) * u_axis + math.sin(tilt) * v_axis
                d_offset = 0.0 if self._prev_offset is None or dt <= 0 else (offset - self._prev_offset) / dt
                self._prev_offset = offset
                error = math.copysign(max(abs(offset) - self.centre_deadband, 0.0), offset)
                lateral = self.centre_gain * error + c.centre_damping_s * d_offset
                if c.centre_integral_per_s2 > 0:
                    limit = c.max_lateral_speed_mps / c.centre_integral_per_s2
                    self._offset_integral = float(np.clip(self._offset_integral + error * dt, -limit, limit))
                    lateral += c.centre_integral_per_s2 * self._offset_integral
                lateral = float(np.clip(lateral, -c.max_lateral_speed_mps, c.max_lateral_speed_mps))
                tilt_error = math.copysign(max(abs(tilt) - c.yaw_deadband_rad, 0.0), tilt)
                yaw_rate = float(np.clip(self.yaw_gain * tilt_error, -c.max_yaw_rate_rad_s, c.max_yaw_rate_rad_s))
            # away from p_0
            if np.dot(direction, right[:3, 3] - self.p0) < 0:
                direction = -direction
            # OU lateral noise velocity (exact discretisation) and yaw jitter
            a = math.exp(-dt / c.lateral_noise_tau_s)
            self._noise_v = a * self._noise_v + self.lateral_noise * math.sqrt(1 - a * a) * self.rng.standard_normal()
            yaw_rate += c.yaw_noise_rad_s * float(self.rng.standard_normal())
            if c.max_yaw_deviation_rad is not None and dt > 0:  # keep the gripper near its start attitude
                lim = c.max_yaw_deviation_rad
                yaw_rate = float(np.clip(yaw_rate, (-lim - self._yaw) / dt, (lim - self._yaw) / dt))
            self._yaw += yaw_rate * dt
            velocity = speed * direction + (lateral + self._noise_v) * v_axis
            norm = float(np.linalg.norm(velocity))
            if norm > MAX_TCP_SPEED_MPS:
                velocity *= MAX_TCP_SPEED_MPS / norm
            self.speed = speed
            new = right.copy()
            new[:3, 3] = right[:3, 3] + velocity * dt
            if c.min_tcp_height_m is not None and new[2, 3] < c.min_tcp_height_m:
                # an operator keeps the fingers off the table: no target below the floor; on it,
                # the tracing goes on along the floor at the tracing speed
                horizontal = np.array([direction[0], direction[1], 0.0])
                norm_h = float(np.linalg.norm(horizontal))
                if norm_h > 1e-6:
                    new[:3, 3] = right[:3, 3] + speed * dt * horizontal / norm_h
                new[2, 3] = max(right[2, 3], c.min_tcp_height_m)
                velocity = (new[:3, 3] - right[:3, 3]) / dt if dt > 0 else np.zeros(3)
            new[:3, :3] = rotation_about_axis(normal, yaw_rate * dt) @ r_tcp
            self.targets["right"] = new
        else:
            self.speed = 0.0
        completion = 1.0 if self.stopped else float(np.clip(self.arc_estimate / self.stop_arc_m, 0.0, 0.99))
        return ExpertCommand(transform_tcp_to_world={a: m.copy() for a, m in self.targets.items()},
                             gripper=self.gripper.copy(), action=self.action_vector(), stopped=self.stopped,
                             contact=contact, completion=completion, velocity=velocity, yaw_rate=yaw_rate)

    def action_vector(self) -> np.ndarray:
        """(16,) the current command as a cartesian vector (left pose, right pose, grippers)."""
        ee = np.concatenate([matrix_to_pose(self.targets["left"]), matrix_to_pose(self.targets["right"])])
        return cartesian_vector(ee, self.gripper)
