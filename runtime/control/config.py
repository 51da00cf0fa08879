"""The tracing controller's settings, validated at construction (DESIGN.md "Runtime loop").

Every threshold of the on-robot loop lives here with its unit and the reason for its
default; ``vitac trace --config FILE`` loads one from YAML (:func:`vitac.runtime.config.load_config`).

Defaults and how they were chosen:

- ``completion_threshold = 0.985`` for ``completion_steps = 3`` consecutive policy steps.
  The completion label is normalised to the demonstration's *own* end, ``I = ||p_t - p_0||
  / ||p_T - p_0||`` (paper eq. 8), and a demonstration ends where the teleoperator stopped,
  inside the final 5 % that counts as success (section IV-D); the simulator's expert stops
  with 1.2-3.5 % of the length left. ``Î = θ`` therefore means about ``θ * 0.965..0.988``
  of the length: θ = 0.95 would stop every trace short (early stopping), θ >= 0.95 / 0.965
  = 0.985 lands inside the final 5 % for every demonstrated stop point. Three steps (0.1 s
  at 30 Hz) reject a one-step spike of the completion head and cost under 1 cm at the
  demonstrations' 40-90 mm/s. A model whose completion plateaus below the threshold still
  stops by imitating the demonstrations' hold and the maximum duration. Per-trace override:
  ``TraceParams.completion_threshold``. The simulator tests
  (tests/runtime/control/test_control_loop.py) exercise the rule end to end.
- ``stop_prediction = "freshest"``, ``fresh_stop_from = 0.8``, ``capture_delay_compensation``
  on. The chunk being executed was predicted from an observation up to a chunk (1 s) old;
  its completion for step ``t`` is a ``t - s`` step extrapolation, and a camera delay
  adds to it unseen. The stop rule reads the newest prediction instead and the chunk is
  placed at its pictures' capture step. Probing starts at 0.8 (the last fifth of a trace)
  so a robot computer does not run the network flat out for the whole trace. Measured
  in the simulator by ``vitac bench stop`` (README, "Stopping at the end").
- ``max_duration_s = 60``: the longest simulated object (0.44 m towel hem) takes 11 s at the
  demonstrations' slowest mean speed (40 mm/s); 60 s leaves room for real objects several
  times longer and for slow, hesitant policies, and still ends a policy that has stalled
  without predicting completion. Per-trace override: ``TraceParams.max_duration_s``.
- ``max_tcp_speed_mps = 0.4`` m/s: the paper's follower limit (section IV-B, robot side: "EE velocity
  limited to 400 mm/s"). The rotation limit (1.5 rad/s) is ours: fast enough for every
  re-orientation the tactile servo needs, slow enough that a wild quaternion cannot whip
  the wrist.
- ``contact_lost_frames = 10`` (0.33 s at 30 Hz): longer than the one- or two-frame
  dropouts of contact extraction at the pad edge, shorter than the time the object needs
  to leave the fingers once it has slipped.
- ``stale_timeout_s = 0.2``: six frames at 30 Hz; a camera that stops delivering for longer
  means the policy would act on a picture of the past.
- ``manipulability_lambda_w = 0.2``: the paper's teleoperator alert (section IV-B, eq. 1,
  "selected via grid search"); ``manipulability_floor_ratio = 0.05`` is our hard floor,
  a quarter of the alert level, where IK steps become large and ill-conditioned.
- Servo rate 250 Hz (ABB EGM's 4 ms cycle); Ruckig acceleration/jerk limits are ours (the
  YuMi description gives none, see ``shared/reference/yumi-kinematics.md``).
- ``max_tcp_speed_mps`` and ``max_tcp_angular_speed_radps`` hold for every streamed servo
  command, not only the 30 Hz waypoints (:mod:`vitac.runtime.control.stream_guard`).
- Servo timing, ``max_servo_gap_s = 0.02`` and ``max_missed_deadlines = 5`` (a miss: a
  period over ``deadline_factor = 1.5`` periods, 6 ms). While no command comes, the robot's
  servo is left on a stale EGM reference, outside our jerk limits, and the stream then
  resumes where it left off: a stop-and-go of the arm. At the 0.4 m/s cap a TCP covers 1.6 mm per 4 ms
  period, so a 20 ms gap (five periods) is an 8 mm hitch, the largest we accept once;
  the old 100 ms was 40 mm. Both stay far below EGM's own communication timeout
  (the ``CommTimeout`` argument of ``EGMSetupUC``, 1 s by default), after which the robot leaves EGM by
  itself: the controller must have stopped in control long before. Five misses in any
  second (2 % of the periods, up from 25 = 10 %) tolerate a rare scheduler hiccup of a
  real-time servo process (its bench target is none) but fault a loop that has started
  to stutter. The simulator's wall-clock paths do not fault on timing (``vitac serve
  --sim`` without a config sets ``deadline_fault = false``; the bench and the real-time
  tests do too); the simulated clock has no jitter.
"""
from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import Field, model_validator

from vitac.runtime.config import ConfigModel
from vitac.runtime.control.bringup_config import BringUpConfig

__all__ = ["ControllerConfig", "TraceParams"]


class ControllerConfig(ConfigModel):
    """Settings of :class:`~vitac.runtime.control.tracing_controller.TracingController`.

    Attributes:
        servo_rate_hz: joint streaming rate in [Hz] (ABB EGM: 250).
        policy_rate_hz: action rate in [Hz]; None = the model's fps (30 in the paper).
        inference_mode: ``async`` (inference off the control thread, latency compensated)
            or ``sync`` (what a synchronous ACT client does: the loop stalls for one whole
            inference at every chunk boundary; for comparison only).
        n_action_steps: actions executed per chunk before the next one takes over; None =
            the whole chunk (the paper's setting, temporal aggregation off).
        temporal_ensembling: ACT's temporal ensembling (query every step, average the
            overlapping predictions with weights ``exp(-m i)``); off in the paper.
        ensembling_coefficient: ``m`` of the ensembling weights [1/step].
        latency_margin_steps: extra policy steps of head start when requesting the next
            chunk, on top of the measured inference latency.
        latency_prior_s: inference latency assumed until one is measured [s]; None =
            measure one warm-up inference at start.
        completion_threshold: predicted completion ``Î`` that counts as done, in [0, 1].
        completion_steps: consecutive policy steps at or above the threshold to stop.
        tactile_end_gate: completion ``Î`` from which the free end seen in the tactile image
            also stops the run (:mod:`~vitac.runtime.control.completion_stop`; not in the
            paper); None = off, the paper's rule alone.
        tactile_end_margin: with the gate set, how far ahead of the pad centre the end may be,
            as a fraction of the tactile image width (0.33: 8 mm on the simulator's 24 mm pad).
        stop_prediction: where the completion for the stop rule comes from: ``freshest``
            (the newest inference, whose observation is at most one inference old) or
            ``chunk`` (the chunk being executed, up to a chunk old; the old behaviour).
        fresh_stop_from: with ``freshest``, once the executed chunk predicts at least this
            completion, the executor is not left idle: every free moment that ends before the
            next chunk request runs an inference on the newest observation for the stop
            decision (async only). 0 = probe all run long.
        capture_delay_compensation: a chunk starts at the policy step its images were
            captured (``t - round(frame age * fps)``, the frame age from the capture
            timestamps), so the actions and completions whose time passed while the
            picture travelled are skipped; False = at the step the observation was read.
        max_duration_s: longest run before a controlled stop [s].
        max_tcp_speed_mps: TCP translation speed limit [m/s] (paper IV-B: 0.4).
        max_tcp_angular_speed_radps: TCP rotation speed limit [rad/s].
        hold_arm: an arm kept still at its start posture whatever the policy says (the
            holding arm); None = execute both arms' poses as the paper does.
        gripper_mode: ``hold`` keeps the start grasp (tracing never opens the fingers);
            ``policy`` executes the predicted openings.
        ik_position_tolerance_m: IK residual accepted [m].
        ik_rotation_tolerance_rad: IK residual accepted [rad].
        joint_limit_margin_rad: targets are kept this far inside the joint limits [rad].
        velocity_scale: fraction of the description's joint velocity limits Ruckig may use.
        max_joint_acceleration_radps2: Ruckig acceleration limit per joint [rad/s^2].
        max_joint_jerk_radps3: Ruckig jerk limit per joint [rad/s^3].
        min_tcp_separation_m: self-collision guard: TCP targets closer than this are pushed
            apart along the line between them [m]; None = off. YuMi's gripper bodies touch at
            about 45 mm between TCPs (the simulator's collision distance), so 0.05 m leaves
            5 mm; the tracing start pinches the object ~60 mm from the holding gripper.
        collision_margin_m: capsule collision check of every IK solution before it is
            streamed (:mod:`vitac.runtime.kinematics.collision`: arm vs arm, body and table): a
            clearance below this faults ``collision`` naming the pair [m]; None = off. 5 mm:
            the IK residual accepted (3 mm) plus 2 mm for calibration and tracking; the
            stream between two checked 30 Hz targets leaves their chord by under 0.1 mm (13 mm
            steps), and the capsules already bound the links. Not more: with the TCP guard at
            its 50 mm and the grippers side by side (the tracing start), the holding forearm's
            end and the sliding gripper keep 8.3 mm of capsule clearance (the smallest over
            ``vitac eval --objects all --trials 3``); 10 mm would fault legal traces.
        min_tcp_height_m: table floor for cartesian actions: a TCP target below this base
            ``z`` is raised onto it before IK (counted in ``ActionToJoints.floor_clamps``), the
            capsule check still runs on the result [m]; None = off (below the table the check
            faults). For a policy that slides along the floor its demonstrations kept (the
            MuJoCo rods: 0.021, fingertips 6 mm above the table).
        start_anchor_s: cartesian policies: the run's first action is taken at the measured
            TCP positions. Its offset from them (per arm, measured minus first action) is added
            to every action and fades linearly to zero over this time [s]; None = off. Every
            limit and check still applies to the shifted targets. Why: the policies trained on
            the MuJoCo demonstrations put the right TCP's first action about 1 cm off its
            measured start, up and toward the holding arm, even on their own training
            episodes. At the tracing start the capsules are 17-19 mm apart, so the capsule
            check faulted 39 of 120 trials of one policy on the first step (issue 17).
        table_z_m: height of the table plane in the robot base frame [m] (the collision check's
            floor; the bundled URDF's base frame has the table surface at z = 0).
        workspace_min_m: lower corner of the allowed TCP box in the robot base frame [m].
        workspace_max_m: upper corner of the allowed TCP box [m].
        contact_lost_frames: consecutive tactile frames without contact that fault.
        stale_timeout_s: a camera frame older than this faults [s].
        frozen_frames: consecutive byte-identical frames of a stream that fault.
        deadline_factor: a servo period longer than this many nominal periods is a miss.
        max_missed_deadlines: more misses than this within one second fault.
        max_servo_gap_s: a single servo gap longer than this faults [s] (see the module
            docstring for both defaults).
        deadline_fault: whether missed deadlines fault (off only for the sync comparison).
        manipulability_lambda_w: warning below ``lambda_w * w_max`` (paper IV-B).
        manipulability_floor_ratio: fault below ``ratio * w_max``.
        record: write every run as an episode file.
        record_tactile_codec: tactile codec of the recordings: ``jpeg`` (quality 95; measured
            in docs/episode-compression.md: <= 0.6 px contact shift, no detection gained or
            lost, ~6x smaller and ~30x cheaper to encode than PNG, which would take most of a
            core at 30 Hz and 480 px) or ``png`` (bit-exact sensor frames). The untouched-gel
            reference frame is always stored losslessly.
        sim_inference_latency_s: in simulated-clock mode, the modelled inference latency
            [s]; None = the measured wall time of each inference.
        bringup: the pre-trace, home and park motions (:class:`BringUpConfig`).
        servo_process: real time, async: run the 250 Hz servo loop (Ruckig and the command
            stream) in its own process (:mod:`vitac.runtime.control.servo_process`) instead
            of a thread that shares the interpreter lock with recording, encoding and
            inference marshalling; the controller's plant thread forwards its rows to the
            robot. Recommended on the robot (``deploy/robot.example.yaml``).
        servo_priority: ``SCHED_FIFO`` priority of the servo process (1-99; None = normal
            scheduling). Needs ``CAP_SYS_NICE``; without it the process runs at normal
            priority and the controller logs a warning.
        servo_cpus: real time, Linux: CPUs the servo loop (thread or process) and the step
            thread are pinned to (None = any). With ``servo_process`` the step thread is not
            pinned, so the servo CPU is the servo process's alone.
        inference_cpus: real time, Linux: CPUs the inference thread is pinned to (None = any);
            with onnxruntime's ``intra_op_threads = 1`` the model then runs on "the other core".
    """

    renamed_fields: ClassVar[dict[str, str]] = {
        "max_tcp_speed": "max_tcp_speed_mps", "max_tcp_angular_speed": "max_tcp_angular_speed_radps",
        "ik_position_tolerance": "ik_position_tolerance_m", "ik_rotation_tolerance": "ik_rotation_tolerance_rad",
        "joint_limit_margin": "joint_limit_margin_rad", "max_joint_acceleration": "max_joint_acceleration_radps2",
        "max_joint_jerk": "max_joint_jerk_radps3", "min_tcp_separation": "min_tcp_separation_m",
        "workspace_min": "workspace_min_m", "workspace_max": "workspace_max_m"}

    servo_rate_hz: float = Field(250.0, gt=0.0, le=2000.0)
    policy_rate_hz: float | None = Field(None, gt=0.0, le=500.0)
    inference_mode: Literal["async", "sync"] = "async"
    n_action_steps: int | None = Field(None, ge=1)
    temporal_ensembling: bool = False
    ensembling_coefficient: float = Field(0.01, ge=0.0)
    latency_margin_steps: int = Field(1, ge=0)
    latency_prior_s: float | None = Field(None, ge=0.0)
    completion_threshold: float = Field(0.985, gt=0.0, le=1.0)
    completion_steps: int = Field(3, ge=1)
    tactile_end_gate: float | None = Field(None, ge=0.0, le=1.0)
    tactile_end_margin: float = Field(0.33, ge=-0.5, le=0.5)
    stop_prediction: Literal["freshest", "chunk"] = "freshest"
    fresh_stop_from: float = Field(0.8, ge=0.0, le=1.0)
    capture_delay_compensation: bool = True
    max_duration_s: float = Field(60.0, gt=0.0)
    max_tcp_speed_mps: float = Field(0.4, gt=0.0, le=1.5)
    max_tcp_angular_speed_radps: float = Field(1.5, gt=0.0, le=10.0)
    hold_arm: Literal["left", "right"] | None = None
    gripper_mode: Literal["hold", "policy"] = "hold"
    ik_position_tolerance_m: float = Field(0.003, gt=0.0)
    ik_rotation_tolerance_rad: float = Field(0.03, gt=0.0)
    joint_limit_margin_rad: float = Field(0.01, ge=0.0)
    velocity_scale: float = Field(0.6, gt=0.0, le=1.0)
    max_joint_acceleration_radps2: float = Field(8.0, gt=0.0)
    max_joint_jerk_radps3: float = Field(80.0, gt=0.0)
    min_tcp_separation_m: float | None = Field(0.05, gt=0.0)
    collision_margin_m: float | None = Field(0.005, ge=0.0, le=0.1)
    min_tcp_height_m: float | None = Field(None, ge=-1.0, le=1.0)
    start_anchor_s: float | None = Field(None, gt=0.0, le=60.0)
    table_z_m: float = Field(0.0, ge=-1.0, le=1.0)
    workspace_min_m: tuple[float, float, float] = (0.05, -0.6, 0.0)
    workspace_max_m: tuple[float, float, float] = (0.8, 0.6, 0.7)
    contact_lost_frames: int = Field(10, ge=1)
    stale_timeout_s: float = Field(0.2, gt=0.0)
    frozen_frames: int = Field(30, ge=2)
    deadline_factor: float = Field(1.5, gt=1.0)
    max_missed_deadlines: int = Field(5, ge=1)
    max_servo_gap_s: float = Field(0.02, gt=0.0)
    deadline_fault: bool = True
    manipulability_lambda_w: float = Field(0.2, gt=0.0, lt=1.0)
    manipulability_floor_ratio: float = Field(0.05, ge=0.0, lt=1.0)
    record: bool = True
    record_tactile_codec: Literal["jpeg", "png"] = "jpeg"
    sim_inference_latency_s: float | None = Field(None, ge=0.0)
    servo_process: bool = False
    servo_priority: int | None = Field(50, ge=1, le=99)
    servo_cpus: list[int] | None = None
    inference_cpus: list[int] | None = None
    bringup: BringUpConfig = Field(default_factory=BringUpConfig)

    @model_validator(mode="after")
    def _check(self) -> "ControllerConfig":
        if any(lo >= hi for lo, hi in zip(self.workspace_min_m, self.workspace_max_m)):
            raise ValueError(f"workspace_min_m {self.workspace_min_m} must be below workspace_max_m {self.workspace_max_m}")
        if self.manipulability_floor_ratio >= self.manipulability_lambda_w:
            raise ValueError(f"manipulability_floor_ratio {self.manipulability_floor_ratio} must be below "
                             f"manipulability_lambda_w {self.manipulability_lambda_w}")
        return self

    @property
    def servo_period_s(self) -> float:
        """Servo period in [s]."""
        return 1.0 / self.servo_rate_hz


class TraceParams(ConfigModel):
    """What a caller may set per trace (the REST ``POST /trace`` body).

    Attributes:
        object_label: free-form name of the object being traced (recorded in the episode).
        completion_threshold: overrides the config's threshold for this run, in [0, 1].
        max_duration_s: overrides the config's maximum duration for this run [s].
        pretrace: run the pre-trace sequence first (open, move to the start posture, tactile
            reference, close, confirm contact; :mod:`vitac.runtime.control.bringup`); the
            trace starts only if every step succeeds.
        operator: who drove a teleoperated run (recorded in the episode).
    """

    object_label: str | None = Field(None, max_length=200)
    completion_threshold: float | None = Field(None, gt=0.0, le=1.0)
    max_duration_s: float | None = Field(None, gt=0.0, le=3600.0)
    pretrace: bool = False
    operator: str | None = Field(None, max_length=100)
