"""The scripted expert's parameters: :class:`ExpertConfig` (ranges drawn per episode) and the TCP speed limit."""
from __future__ import annotations

from pydantic import Field, model_validator

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import ConfigError

__all__ = ["MAX_TCP_SPEED_MPS", "ExpertConfig", "ENGINE_EXPERT_OVERRIDES", "expert_config_for"]

#: The paper's end-effector speed limit [m/s] (section IV-A: 400 mm/s).
MAX_TCP_SPEED_MPS = 0.4


class ExpertConfig(ConfigModel):
    """Parameters of the scripted expert (ranges are sampled once per episode from its seed).

    Attributes:
        fps: control rate [Hz] (the episode rate, 30).
        speed_mps: (min, max) range of the episode's mean tracing speed [m/s] (human: 40-90 mm/s).
        speed_modulation: relative amplitude of the slow random speed modulation [-].
        speed_period_s: time scale of the speed modulation [s].
        ramp_s: time to accelerate from rest at the start [s].
        centre_gain_per_s: (min, max) range of ``k_p`` of the offset correction [1/s].
        centre_damping_s: ``k_d`` of the offset correction [s].
        centre_integral_per_s2: ``k_i`` of the offset correction [1/s^2] (0: PD, the geometric
            engine's; the integral is clipped so ``k_i int e`` stays within ``max_lateral_speed_mps``).
        centre_deadband_m: (min, max) range of the offset a human does not bother to correct [m].
        max_lateral_speed_mps: saturation of the correction speed [m/s].
        yaw_gain_per_s: (min, max) range of ``k_yaw`` of the tilt correction [1/s].
        yaw_deadband_rad: tilt left uncorrected [rad].
        max_yaw_rate_rad_s: saturation of the yaw rate [rad/s].
        lateral_noise_mps: (min, max) range of the stationary std of the OU lateral noise
            velocity [m/s].
        lateral_noise_tau_s: correlation time of the lateral noise [s].
        yaw_noise_rad_s: std of the yaw-rate jitter [rad/s].
        reaction_delay_s: (min, max) reaction delay of the tactile servo [s].
        stop_delay_s: (min, max) delay of the "eyes" that decide the stop [s].
        stop_margin_fraction: (min, max) remaining length at the stop, as a fraction of the
            object length; must lie inside ``final_fraction`` so a good stop is a success.
        final_fraction: the terminal fraction of the length that counts as the end (0.05).
        no_contact_speed_factor: speed multiplier while the tactile image shows no contact.
        hold_s: time the expert keeps recording, stationary, after its stop [s].
        min_tcp_height_m: lowest right-TCP height the expert commands, world ``z`` [m]
            (None: no floor, the geometric engine's).
        max_yaw_deviation_rad: largest total yaw about the pad normal from the start attitude
            the expert commands [rad] (None: unbounded, the geometric engine's).
        safety_margin_m: capsule clearance every joint target of the expert must keep, the
            deployed controller's ``collision_margin_m`` (:mod:`vitac.runtime.kinematics.collision`)
            [m]; a closer target ends the episode as a collision, as the controller's fault
            would, so no demonstration teaches a pose the controller refuses (None: unchecked,
            the geometric engine's).
    """

    fps: float = Field(30.0, gt=0)
    speed_mps: tuple[float, float] = (0.04, 0.09)
    speed_modulation: float = Field(0.3, ge=0, lt=1)
    speed_period_s: float = Field(2.5, gt=0)
    ramp_s: float = Field(0.4, ge=0)
    centre_gain_per_s: tuple[float, float] = (2.0, 4.0)
    centre_damping_s: float = Field(0.05, ge=0)
    centre_integral_per_s2: float = Field(0.0, ge=0)
    centre_deadband_m: tuple[float, float] = (0.0005, 0.002)
    max_lateral_speed_mps: float = Field(0.03, gt=0)
    yaw_gain_per_s: tuple[float, float] = (1.0, 2.0)
    yaw_deadband_rad: float = Field(0.01, ge=0)
    max_yaw_rate_rad_s: float = Field(0.8, gt=0)
    lateral_noise_mps: tuple[float, float] = (0.002, 0.006)
    lateral_noise_tau_s: float = Field(0.6, gt=0)
    yaw_noise_rad_s: float = Field(0.03, ge=0)
    reaction_delay_s: tuple[float, float] = (0.10, 0.25)
    stop_delay_s: tuple[float, float] = (0.1, 0.3)
    stop_margin_fraction: tuple[float, float] = (0.012, 0.035)
    final_fraction: float = Field(0.05, gt=0, lt=1)
    no_contact_speed_factor: float = Field(0.3, ge=0, le=1)
    hold_s: float = Field(0.5, ge=0)
    min_tcp_height_m: float | None = Field(None, ge=0)
    max_yaw_deviation_rad: float | None = Field(None, gt=0)
    safety_margin_m: float | None = Field(None, ge=0)

    @model_validator(mode="after")
    def _ranges(self) -> "ExpertConfig":
        if self.speed_mps[1] * (1 + self.speed_modulation) > MAX_TCP_SPEED_MPS:
            raise ValueError(f"speed_mps {self.speed_mps} with modulation {self.speed_modulation} exceeds the "
                             f"{MAX_TCP_SPEED_MPS} m/s limit")
        for name in ("speed_mps", "centre_gain_per_s", "centre_deadband_m", "yaw_gain_per_s", "lateral_noise_mps",
                     "reaction_delay_s", "stop_delay_s", "stop_margin_fraction"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"{name} must be a range 0 <= min <= max, got {(lo, hi)}")
        if self.stop_margin_fraction[1] >= self.final_fraction:
            raise ValueError(f"stop_margin_fraction {self.stop_margin_fraction} must lie inside final_fraction "
                             f"{self.final_fraction}")
        return self


#: Expert settings that differ per simulator engine (field -> value over :class:`ExpertConfig`'s
#: defaults, which are the geometric engine's). The MuJoCo figures and why: docs/simulator-mujoco.md.
ENGINE_EXPERT_OVERRIDES: dict[str, dict] = {
    "geometric": {},
    # the hanging tail drags the rod toward the fingertips at ~0.5 mm of offset per mm slid,
    # whatever the speed: slide slower and start gently, react faster, centre harder with an
    # integral that leads the steady drift; run low, the TCP 21 mm above the table (fingertips
    # 6 mm, the controller's margin is 5), where the tail enters the pinch at a shallow angle
    # and the pad can still move down after the rod (measured in docs/simulator-mujoco.md)
    "mujoco": {"speed_mps": (0.02, 0.03), "ramp_s": 1.0, "centre_gain_per_s": (6.0, 8.0),
               "centre_integral_per_s2": 15.0, "max_lateral_speed_mps": 0.06, "reaction_delay_s": (0.05, 0.08),
               "centre_deadband_m": (0.0, 0.0005), "min_tcp_height_m": 0.021,
               "max_yaw_deviation_rad": 0.35, "safety_margin_m": 0.005},
}


#: Settings over the engine's that differ per object kind ((engine, kind) -> fields). On MuJoCo
#: the hem leaves the pinch 66-73 deg below horizontal: 25 mm above the table the pad drags
#: it off (20 demonstrations each, seed 100: towel 5/20, cloth 8/20; at 50 mm 14 and 18).
KIND_EXPERT_OVERRIDES: dict[tuple[str, str], dict] = {
    ("mujoco", "2d"): {"min_tcp_height_m": 0.05},
}


def expert_config_for(engine: str = "geometric", kind: str = "1d", **overrides) -> ExpertConfig:
    """The expert's configuration on simulator ``engine`` (``geometric`` or ``mujoco``) for objects
    of ``kind`` (``1d`` or ``2d``), plus ``overrides``.

    Raises:
        ConfigError: an unknown engine or kind (names the known ones).
        pydantic.ValidationError: an invalid field value.
    """
    if engine not in ENGINE_EXPERT_OVERRIDES:
        raise ConfigError("engine", engine, f"one of {sorted(ENGINE_EXPERT_OVERRIDES)}")
    if kind not in ("1d", "2d"):
        raise ConfigError("kind", kind, "'1d' or '2d'")
    return ExpertConfig(**{**ENGINE_EXPERT_OVERRIDES[engine], **KIND_EXPERT_OVERRIDES.get((engine, kind), {}),
                           **overrides})
