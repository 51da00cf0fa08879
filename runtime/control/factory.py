"""Builders of a ready :class:`TracingController`: the simulator default and from a daemon config.

``build_sim_controller`` is what ``vitac trace --sim`` and ``vitac serve --sim`` use: the
embedded simulator (:class:`~vitac.runtime.control.plant.SimPlant`), a policy (an exported
ONNX file, a :class:`~vitac.runtime.policy_base.Policy`, or the scripted expert), and the
controller. ``build_controller_from_config`` maps the daemon's ``robot.yaml`` document
(``backend: sim | egm``) onto the same.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from vitac.runtime.config import build_config
from vitac.runtime.control.config import ControllerConfig
from vitac.runtime.control.plant import HardwarePlant, SimPlant
from vitac.runtime.control.tracing_controller import TracingController
from vitac.runtime.errors import ConfigError
from vitac.runtime.policy_base import Policy

__all__ = ["build_sim_controller", "build_controller_from_config", "build_expert_policy", "load_policy",
           "EXPERT_CONTROLLER_DEFAULTS"]

#: Controller settings the scripted expert needs: it re-plans at every call (its chunk is an
#: extrapolation), so one action per chunk and, in simulated time, no modelled latency; its
#: completion is exactly 1.0 once it has decided to stop (below 0.99 before), so the
#: threshold sits between the two.
EXPERT_CONTROLLER_DEFAULTS = {"n_action_steps": 1, "sim_inference_latency_s": 0.0, "latency_margin_steps": 0,
                              "completion_threshold": 0.995}


def build_expert_policy(plant: SimPlant, chunk_size: int = 10) -> Policy:
    """The simulator's scripted tactile-servo expert behind the Policy interface (sim only)."""
    from vitac.runtime.sim.expert import TactileServoExpert
    from vitac.runtime.sim.expert_policy import ExpertPolicy

    env = plant.env
    extractor = None
    if getattr(env.config, "engine", "geometric") == "mujoco":  # GelSight shading: extract against the gel
        from vitac.runtime.contact import ContactExtractor

        extractor = ContactExtractor(reference=env.tactile_reference())
    from vitac.runtime.sim.expert_config import expert_config_for

    config = expert_config_for(getattr(env.config, "engine", "geometric"), env.preset.kind)  # per engine and kind
    expert = TactileServoExpert(env.pad, env.transform_pad_to_tcp, config, extractor=extractor)

    def start():
        e = plant.env
        return (plant.seed, e.tcp_poses(), e.robot.read_state().gripper, e.p0, e.preset.length_m)

    return ExpertPolicy(expert, lambda: float(plant.env.truth().arc_length_m), start, chunk_size=chunk_size)


def load_policy(model: str | Path, onnx_config: dict | None = None, remote: dict | None = None) -> Policy:
    """An :class:`~vitac.runtime.policy.OnnxPolicy` from a file, or a
    :class:`~vitac.runtime.remote.RemotePolicy` when ``model`` is a policy server's address
    (``ws://host:port[?image_codec=jpeg&jpeg_quality=90]``; docs/remote-policy.md).

    Args:
        model: an exported ``.onnx`` file or ``ws://host:port``.
        onnx_config: :class:`~vitac.runtime.policy.OnnxPolicyConfig` fields (a file only; the
            server chooses its own providers, so they are ignored for an address).
        remote: :class:`~vitac.runtime.remote.RemotePolicyConfig` fields other than ``url``
            (``token_file``, ``image_codec``, ``jpeg_quality``, timeouts); the address's query
            string overrides them. The token also comes from ``VITAC_POLICY_TOKEN[_FILE]``.

    Raises:
        ModelError: missing file, foreign schema, bad metadata; RemotePolicyError (a
            ModelError) when the server refuses, is unreachable or speaks another protocol.
    """
    from vitac.runtime.remote.address import is_remote_model

    if is_remote_model(model):
        from vitac.runtime.remote import RemotePolicy, parse_remote_model

        url, query = parse_remote_model(model)
        return RemotePolicy.connect({**(remote or {}), **query, "url": url})
    from vitac.runtime.policy import OnnxPolicy, OnnxPolicyConfig

    cfg = build_config(OnnxPolicyConfig, onnx_config or {})
    return OnnxPolicy.load(model, cfg)


def _controller_config(config: ControllerConfig | dict | None, expert: bool) -> ControllerConfig:
    if isinstance(config, ControllerConfig):
        return config
    data = dict(EXPERT_CONTROLLER_DEFAULTS) if expert else {}
    data.update(config or {})
    return build_config(ControllerConfig, data)


#: Smallest tactile render the factory makes when only ``image_size`` is given [px].
MIN_TACTILE_PX = 96


def _sim_config(image_size: int | None, tactile_size: int | None = None):
    if image_size is None and tactile_size is None:
        return None
    from vitac.runtime.sim.sim_config import SimConfig
    from vitac.runtime.tactile import TactilePad

    top = image_size or SimConfig().top_size_px[0]
    # contact extraction (and the expert) need >= 96 px of tactile image; smaller top images are fine
    tac = tactile_size or max(image_size or TactilePad().image_width_px, MIN_TACTILE_PX)
    return SimConfig(top_size_px=(top, top), pad=TactilePad(image_width_px=tac, image_height_px=tac))


def build_sim_controller(object: str = "cable", model: str | Path | Policy | None = None,
                         episodes_dir: str | Path = "episodes", seed: int = 0, realtime: bool = True,
                         config: ControllerConfig | dict | None = None, policy: str = "onnx",
                         image_size: int | None = None, sim_config: Any = None,
                         onnx_config: dict | None = None, tactile_size: int | None = None,
                         sim_overrides: dict | None = None) -> TracingController:
    """A controller on the embedded simulator.

    Args:
        object: simulator object preset (``cable``, ``shoelace``, ``towel``, ``cloth``, ``rope``, ``napkin``).
        model: an exported ``.onnx`` path, a :class:`Policy`, or None (no model: ``start``
            refuses, unless ``policy="expert"``).
        episodes_dir: where runs are recorded.
        seed: seed of the first scene (each start uses the next).
        realtime: wall-clock threads (daemon, bench) or the simulated clock (tests, CLI).
        config: controller settings (a :class:`ControllerConfig` or a dict of overrides).
        policy: ``onnx`` (use ``model``) or ``expert`` (the scripted expert; ``model`` ignored).
        image_size: render size of both cameras [px] (None = the simulator's default, 480).
        tactile_size: tactile render size [px]; None = ``max(image_size, 96)`` (contact extraction
            wants >= 96 px).
        sim_config: a full SimConfig (overrides ``image_size``).
        sim_overrides: SimConfig fields set on top of whichever SimConfig is used (validated).
        onnx_config: :class:`~vitac.runtime.policy.OnnxPolicyConfig` fields (providers, threads).

    Raises:
        SimError: unknown object. ModelError: the model cannot be loaded.
    """
    from vitac.runtime.kinematics import YumiKinematics

    if policy not in ("onnx", "expert"):
        raise ConfigError("policy", policy, "expected 'onnx' or 'expert'")
    kin = YumiKinematics()
    sim_cfg = sim_config if sim_config is not None else _sim_config(image_size, tactile_size)
    if sim_overrides:
        from vitac.runtime.sim.sim_config import SimConfig

        base = sim_cfg if sim_cfg is not None else SimConfig()
        sim_cfg = build_config(SimConfig, {**base.model_dump(), **sim_overrides})
    plant = SimPlant(object, seed=seed, sim_config=sim_cfg, kinematics=kin)
    if policy == "expert":
        pol: Policy | None = build_expert_policy(plant)
    elif model is None or isinstance(model, Policy):
        pol = model
    else:
        pol = load_policy(model, onnx_config)
    cfg = _controller_config(config, expert=policy == "expert")
    return TracingController(plant, pol, kin, cfg, episodes_dir=episodes_dir, realtime=realtime, seed=seed)


def build_controller_from_config(doc: dict[str, Any]) -> TracingController:
    """The controller a daemon config document describes (``vitac.server.config.DaemonConfig`` dumped).

    Keys used: ``backend`` (``sim`` | ``egm``), ``model``, ``policy`` (``onnx`` | ``expert``),
    ``episodes_dir``, ``sim`` (``object``, ``seed``, ``image_size``, ``realtime``), ``robot``
    (EGM: :class:`~vitac.runtime.robots.egm.EgmConfig` fields plus ``cameras``: name ->
    ``{source, width, height, fps, capture_latency_s}`` (the tactile one also ``calibration``: a
    ``vitac tactile calibrate`` file), ``object``, ``object_kind``), ``controller``
    (:class:`ControllerConfig` fields).

    Raises:
        ConfigError: unknown backend or a bad field.
    """
    backend = doc.get("backend", "sim")
    episodes_dir = doc.get("episodes_dir") or "episodes"
    controller_cfg = doc.get("controller") or {}
    if backend == "sim":
        sim = doc.get("sim") or {}
        return build_sim_controller(object=sim.get("object", "cable"), model=doc.get("model"),
                                    episodes_dir=episodes_dir, seed=int(sim.get("seed", 0)),
                                    realtime=bool(sim.get("realtime", True)), config=controller_cfg,
                                    policy=doc.get("policy", "onnx"), image_size=sim.get("image_size"))
    if backend != "egm":
        raise ConfigError("backend", backend, "expected 'sim' or 'egm'")
    from vitac.runtime.capture import OpenCVCamera
    from vitac.runtime.kinematics import YumiKinematics
    from vitac.runtime.robots.egm import EgmConfig, EgmRobot

    robot_doc = dict(doc.get("robot") or {})
    cams = robot_doc.pop("cameras", None) or {}
    obj = robot_doc.pop("object", "unknown")
    kind = robot_doc.pop("object_kind", "1d")
    if set(cams) != {"top", "tactile"}:
        raise ConfigError("robot.cameras", sorted(cams), "expected 'top' and 'tactile' entries {source, width, height, fps}")
    kin = YumiKinematics()
    egm = build_config(EgmConfig, robot_doc)
    cfg = _controller_config(controller_cfg, expert=False)
    servo = None
    if cfg.servo_process and cfg.inference_mode == "async":
        # the servo process owns the EGM sockets; the plant reads its feedback (ServoRobot)
        from vitac.runtime.control.servo_process import ServoProcess, ServoRobot
        from vitac.runtime.control.streaming import streamer_limits

        if cfg.gripper_mode != "hold":
            raise ConfigError("controller.gripper_mode", cfg.gripper_mode,
                              "'hold' with controller.servo_process (no RWS calls in the servo loop)")
        servo = ServoProcess(**streamer_limits(kin, cfg), cpus=cfg.servo_cpus, priority=cfg.servo_priority,
                             robot={"kind": "egm", "config": egm.model_dump(mode="json"), "lower": kin.lower,
                                    "upper": kin.upper, "velocity_limit": kin.velocity_limit},
                             start_timeout_s=egm.connect_timeout_s + 20.0)
        grippers = None
        if egm.rws_url:
            from vitac.runtime.robots.rws_grippers import RwsGrippers

            grippers = RwsGrippers(egm.rws_url, egm.rws_user, egm.rws_password, egm.rws_timeout_s)
        robot = ServoRobot(servo, gripper=egm.gripper_assumed_m, feedback_timeout_s=egm.feedback_timeout_s,
                           grippers=grippers)
    else:
        robot = EgmRobot(egm, kin.lower, kin.upper, velocity_limit=kin.velocity_limit)
    extractor = _real_sensor_extractor(cams["tactile"].get("calibration"))
    cameras = {name: OpenCVCamera(c.get("source", 0), name=name, width=c.get("width"), height=c.get("height"),
                                  fps=c.get("fps"), capture_latency_s=float(c.get("capture_latency_s", 0.0)))
               for name, c in cams.items()}
    plant = HardwarePlant(robot, cameras, object_name=obj, object_kind=kind)
    model = doc.get("model")
    pol = load_policy(model) if model else None
    return TracingController(plant, pol, kin, cfg, episodes_dir=episodes_dir, realtime=True, servo=servo,
                             extractor=extractor)


def _real_sensor_extractor(calibration: str | None):
    """The contact extractor of a real tactile sensor: it needs a reference (no hotspot taken for a
    contact); with ``robot.cameras.tactile.calibration`` the sensor's calibration (reference, noise,
    gel region; ``vitac tactile calibrate``), else the pre-trace's reference at the first grasp."""
    from vitac.runtime.contact import ContactConfig, ContactExtractor
    from vitac.runtime.contact.calibration import SensorCalibration

    extractor = ContactExtractor(ContactConfig(require_reference=True, drift_refit_frames=8))  # one stream
    if calibration:
        extractor.set_calibration(SensorCalibration.load(calibration))
    return extractor
