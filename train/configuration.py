"""Policy and training configuration (importable without torch), with the `paper` and `small` presets.

:class:`PolicyConfig` is everything that shapes the network (it travels in the checkpoint
and the ONNX metadata); :class:`TrainConfig` adds the data, losses and optimiser. Both are
pydantic models (``extra="forbid"``), validated at construction; a bad value raises
:class:`~vitac.runtime.errors.ConfigError` naming the field when built with
:func:`vitac.runtime.config.build_config`.

The ablation switches of the paper's Table I (section V-C):

============================  =================================================
Table I row                   switch
============================  =================================================
w/o Vision                    ``policy.use_vision = False`` (no top backbone)
w/o Tactile                   ``policy.use_tactile = False`` (no tactile backbone)
w/o Center Loss               ``loss.use_centre_loss = False`` (plain masked L1, eq. 2)
w/o Task Loss                 ``policy.use_completion_head = False`` (no head, no eq. 10)
Joint Space                   ``policy.state_space = "joint"``
============================  =================================================

:data:`ABLATIONS` maps a short name to the overrides of each row (``vitac train --ablation``).
"""
from __future__ import annotations

import copy
from typing import Any, Literal

from pydantic import Field, model_validator

from vitac.runtime.config import ConfigModel, build_config
from vitac.runtime.errors import ConfigError

__all__ = [
    "ABLATIONS", "PRESETS", "AugmentConfig", "DataConfig", "LossConfig", "OptimConfig",
    "PolicyConfig", "TrainConfig", "apply_overrides", "preset",
]

CAMERAS: tuple[str, str] = ("top", "tactile")


class PolicyConfig(ConfigModel):
    """The ViTac ACT network (paper section IV-C; ACT, Zhao et al. 2023).

    Attributes:
        state_space: ``cartesian`` (2 × (xyz + qw qx qy qz) + 2 grippers, the paper's
            choice) or ``joint`` (14 joints + 2 grippers, the Table I ablation).
        state_dim / action_dim: length of the state and action vectors (16).
        chunk_size: ``k``, actions (and completion indices) predicted per inference.
        fps: control rate the data was recorded at [Hz]; the chunk spans ``k / fps`` [s].
        top_size / tactile_size: network input ``(width, height)`` [px] of each camera,
            equal to that camera's preprocessing output size.
        d_model, n_heads, dim_feedforward, n_encoder_layers, n_decoder_layers,
            n_vae_encoder_layers, latent_dim, dropout, pre_norm: the transformer (ACT).
        n_decoder_layers: ACT's code builds 7 decoder layers but, through a bug, only
            the first shapes the output (tonyzhaozh/act issue 25; LeRobot uses 1). We
            default to 1: what ACT effectively trained, and 6 fewer layers of compute.
        backbone_width: channels of ResNet18's stem (64 = torchvision's ResNet18, whose
            ImageNet weights then load by name); stages use 1, 2, 4, 8 × this.
        backbone_norm: ``frozen`` = FrozenBatchNorm2d as ACT (meant for ImageNet weights);
            ``batch`` = trainable BatchNorm2d (for training from random init, as the
            small sim config does; an un-normalised random ResNet trains poorly).
        use_vae: the CVAE encoder (ACT); off = deterministic, z = 0 always, no KL.
        use_vision / use_tactile / use_completion_head: Table I ablation switches.
        top_start_frame: the top backbone reads the current frame and the run's first frame
            side by side, ``(top_size[1], 2 * top_size[0])`` (not in the paper: a head that
            sees one frame loses the rods' free end under the wrist, and the first frame of
            the trace shows the whole object; issue 17). The top preprocessing carries it
            (``start_frame``) so the robot composes the same image.
    """

    state_space: Literal["cartesian", "joint"] = "cartesian"
    state_dim: int = Field(16, ge=1)
    action_dim: int = Field(16, ge=1)
    chunk_size: int = Field(60, ge=1, le=1000)
    fps: float = Field(30.0, gt=0)
    top_size: tuple[int, int] = (480, 480)
    tactile_size: tuple[int, int] = (480, 480)
    d_model: int = Field(512, ge=8)
    n_heads: int = Field(8, ge=1)
    dim_feedforward: int = Field(3200, ge=8)
    n_encoder_layers: int = Field(4, ge=1)
    n_decoder_layers: int = Field(1, ge=1)
    n_vae_encoder_layers: int = Field(4, ge=1)
    latent_dim: int = Field(32, ge=1)
    dropout: float = Field(0.1, ge=0.0, lt=1.0)
    pre_norm: bool = False
    backbone_width: int = Field(64, ge=4)
    backbone_norm: Literal["frozen", "batch"] = "frozen"
    use_vae: bool = True
    use_vision: bool = True
    use_tactile: bool = True
    use_completion_head: bool = True
    top_start_frame: bool = False

    @model_validator(mode="after")
    def _check(self) -> "PolicyConfig":
        if self.d_model % 4:
            raise ValueError(f"d_model ({self.d_model}) must be a multiple of 4 (2D sinusoidal positions)")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model ({self.d_model}) must be divisible by n_heads ({self.n_heads})")
        for name in ("top_size", "tactile_size"):
            w, h = getattr(self, name)
            if w < 32 or h < 32:
                raise ValueError(f"{name} {(w, h)}: each side must be >= 32 px (ResNet18 stride 32)")
        if self.backbone_width % 4:
            raise ValueError(f"backbone_width ({self.backbone_width}) must be a multiple of 4")
        return self

    @property
    def cameras(self) -> tuple[str, ...]:
        """The cameras the network reads, in token order."""
        return tuple(c for c, on in zip(CAMERAS, (self.use_vision, self.use_tactile)) if on)


class LossConfig(ConfigModel):
    """Weights of the total loss ``L = L_center + λ_reg·L_KL + λ_task·L_task`` (paper eq. 11).

    Attributes:
        lambda_reg: ``λ_reg`` (paper: 100).
        lambda_task: ``λ_task`` (paper: 100); unused when the policy has no completion head.
        use_centre_loss: weight the L1 by the centre weight ``w_t`` (eqs. 4–5); off =
            plain masked L1 (eq. 2), Table I "w/o Center Loss".
        centre_weight_shift: weight action ``a_{t+j}`` by ``w_{t+j+shift}``. 0 is eq. 5 as
            printed; 1 weights each action by the contact it leads to.
        mask_task_padding: leave chunk steps past the episode end out of ``L_task``. Off
            (default): those steps are labelled with the episode's last completion, so the
            head learns "done" beyond the end — what the stop rule needs near the end.
    """

    lambda_reg: float = Field(100.0, ge=0.0)
    lambda_task: float = Field(100.0, ge=0.0)
    use_centre_loss: bool = True
    centre_weight_shift: int = Field(0, ge=0, le=10)
    mask_task_padding: bool = False


class OptimConfig(ConfigModel):
    """AdamW with a separate backbone learning rate (ACT), gradient clipping.

    Attributes:
        lr: learning rate of everything but the backbones.
        lr_backbone: learning rate of the two ResNet18 backbones.
        weight_decay: AdamW decoupled weight decay.
        grad_clip_norm: global gradient-norm clip (<= 0: off).
        warmup_steps: linear learning-rate warm-up (0 = none).
        schedule: ``constant`` after warm-up (ACT) or ``cosine`` decay to ``min_lr_ratio`` × lr
            over the run (the small preset: a short budget ends better annealed).
        min_lr_ratio: floor of the cosine schedule, as a fraction of the learning rate.
    """

    lr: float = Field(1e-5, gt=0)
    lr_backbone: float = Field(1e-5, ge=0)
    weight_decay: float = Field(1e-4, ge=0)
    grad_clip_norm: float = 10.0
    warmup_steps: int = Field(0, ge=0)
    schedule: Literal["constant", "cosine"] = "constant"
    min_lr_ratio: float = Field(0.1, ge=0.0, le=1.0)


class AugmentConfig(ConfigModel):
    """Brightness, contrast and gamma jitter (paper section V-A), per sample.

    Factors are drawn uniformly from ``[1 - x, 1 + x]``. The paper does not say which
    images it jittered; we default to both: the top camera sees lighting changes, and the
    tactile image's brightness drifts with LED ageing and gel wear, while its labels
    (contact, centre weight, completion) are computed from the un-jittered frames, so
    jitter never corrupts a label.

    Beyond the paper, ``channel_permutation`` swaps the RGB channels of a sample (one of the
    five non-identity orders, uniformly) with that probability. It is off in the ``paper``
    preset and on (0.5) in ``small``: in the simulator the seen objects are white, red, blue
    and yellow and the unseen ones green and pink, and a policy trained on four colours reads
    a green rope as "no object" and falls back on the mean traced length for its completion
    (measured: predicted completion 7-8 % behind the truth at the rope's end, 0 % success).
    Permuting channels keeps shape, width and contrast and makes colour uninformative. It is
    applied to the top camera only: the tactile image's colours come from the sensor's LEDs,
    not from the object.

    Attributes:
        brightness, contrast, gamma: jitter half-widths (0 = off).
        cameras: which cameras are jittered.
        channel_permutation: probability of permuting a sample's RGB channels (0 = off).
        permute_cameras: which cameras get channel permutation.
    """

    brightness: float = Field(0.2, ge=0.0, lt=1.0)
    contrast: float = Field(0.2, ge=0.0, lt=1.0)
    gamma: float = Field(0.2, ge=0.0, lt=1.0)
    cameras: tuple[Literal["top", "tactile"], ...] = CAMERAS
    channel_permutation: float = Field(0.0, ge=0.0, le=1.0)
    permute_cameras: tuple[Literal["top", "tactile"], ...] = ("top",)


class DataConfig(ConfigModel):
    """Where samples come from and how (section V-A).

    Attributes:
        preprocessing: camera -> :class:`~vitac.runtime.preprocessing.ImagePreprocessing`
            as a dict (``model_dump()``); its size must equal the policy's input size. The
            same objects go in the checkpoint and the ONNX metadata (no train/serve skew).
        val_fraction: share of episodes held out for validation (split by episode).
        samples_per_episode: random starts drawn per episode per pass (ACT: 1).
        cache_images: keep every decoded, resized frame in memory (fast; needs
            ``T × H × W × 6`` bytes per episode) or read them from the file each time.
        num_workers: DataLoader worker processes (0 = in the training process).
        std_floor: lower bound on the per-element std used for normalisation.
        start_share: share of training starts drawn from each episode's first
            ``start_window_s`` seconds (0 = uniform, as ACT). Not in the paper: a run's first
            action is sent from rest, with no closed loop yet to correct it, and the start is
            what the MuJoCo policies fit worst (docs/simulator-mujoco.md, session 10).
            Validation starts stay uniform.
        start_window_s: that window [s].
    """

    preprocessing: dict[str, dict[str, Any]] = Field(default_factory=dict)
    val_fraction: float = Field(0.1, ge=0.0, lt=1.0)
    samples_per_episode: int = Field(1, ge=1)
    cache_images: bool = True
    num_workers: int = Field(0, ge=0)
    std_floor: float = Field(1e-2, gt=0)
    start_share: float = Field(0.0, ge=0.0, lt=1.0)
    start_window_s: float = Field(1.0, gt=0.0)
    augment: AugmentConfig = Field(default_factory=AugmentConfig)


class TrainConfig(ConfigModel):
    """One training run: the policy plus data, losses, optimiser and schedule.

    Attributes:
        name: preset name this config started from (informational).
        epochs: passes over the training episodes (section V-A: 15,000).
        batch_size: samples per optimiser step per process.
        seed: seeds python, numpy and torch (+ rank under DDP).
        device: ``auto`` (cuda if present, else cpu), ``cpu`` or ``cuda``.
        precision: ``auto`` (bf16 autocast where the hardware has bf16 units: CUDA or a
            CPU with AVX512-BF16/AMX; else fp32), ``fp32`` or ``bf16``.
        channels_last: convolution memory layout (faster with oneDNN / cuDNN).
        compile: run the network through ``torch.compile`` (TorchInductor: fused element-wise
            kernels, dropout and norms; the matmuls and convolutions stay oneDNN/BLAS). A
            one-off compile of about 2 minutes on a 2-core CPU, then faster steps
            (``vitac bench train`` measures both); off by default so short runs don't pay it.
        fused_optimizer: AdamW's fused kernel (one pass over the parameters per step) rather
            than the per-tensor ``foreach`` one; falls back when the device has none.
        val_every: validate every N epochs (the best checkpoint is chosen on it).
        checkpoint_every: write the ``last`` checkpoint every N epochs.
        pretrained_backbone: local torchvision ResNet18 ImageNet weights (``.pth`` or
            ``.safetensors``); None = random init (the log says which).
        num_threads: torch intra-op threads (0 = cores / local processes).
    """

    name: str = "custom"
    policy: PolicyConfig = Field(default_factory=PolicyConfig)
    loss: LossConfig = Field(default_factory=LossConfig)
    optim: OptimConfig = Field(default_factory=OptimConfig)
    data: DataConfig = Field(default_factory=DataConfig)
    epochs: int = Field(15000, ge=1)
    batch_size: int = Field(8, ge=1)
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    precision: Literal["auto", "fp32", "bf16"] = "auto"
    channels_last: bool = True
    compile: bool = False
    fused_optimizer: bool = True
    val_every: int = Field(1, ge=1)
    checkpoint_every: int = Field(1, ge=1)
    pretrained_backbone: str | None = None
    num_threads: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _check(self) -> "TrainConfig":
        sizes = {"top": self.policy.top_size, "tactile": self.policy.tactile_size}
        for camera, prep in self.data.preprocessing.items():
            if camera not in sizes:
                raise ValueError(f"data.preprocessing: unknown camera {camera!r}, expected one of {CAMERAS}")
            size = tuple(prep.get("size", (480, 480)))
            if size != sizes[camera]:
                raise ValueError(f"data.preprocessing.{camera}.size {size} differs from policy.{camera}_size "
                                 f"{sizes[camera]}: the network input must be the preprocessing output")
            start = prep.get("start_frame")  # absent: follows the policy (preprocessing_for)
            if start is not None and bool(start) != (camera == "top" and self.policy.top_start_frame):
                raise ValueError(f"data.preprocessing.{camera}.start_frame {start} disagrees with "
                                 f"policy.top_start_frame {self.policy.top_start_frame}: set the policy's switch "
                                 f"(only the top camera takes a start frame)")
        return self

    def preprocessing_for(self, camera: str) -> dict[str, Any]:
        """The preprocessing dict of ``camera`` (whole frame resized to the input size by default;
        the top camera's ``start_frame`` is ``policy.top_start_frame``)."""
        size = self.policy.top_size if camera == "top" else self.policy.tactile_size
        out = dict(self.data.preprocessing.get(camera) or {"crop": None, "size": size, "interpolation": "area"})
        out.setdefault("start_frame", camera == "top" and self.policy.top_start_frame)
        return out


def _paper() -> dict[str, Any]:
    return {"name": "paper"}


def _small() -> dict[str, Any]:
    # 96² images, narrow ResNets (16-channel stem: 0.7 M parameters each instead of 11.2 M)
    # and a 192-wide transformer: the exported graph stays well under 20 MB, and 100 sim demos
    # train on a 2-core CPU in about half an hour. Chunk 30 = 1 s at 30 Hz: the small policy
    # re-plans from fresh tactile feedback every second (the paper's 60 = 2 s).
    return {
        "name": "small",
        "policy": {"chunk_size": 30, "top_size": (96, 96), "tactile_size": (96, 96), "d_model": 192,
                   "n_heads": 6, "dim_feedforward": 768, "n_encoder_layers": 2, "n_decoder_layers": 1,
                   "n_vae_encoder_layers": 2, "latent_dim": 32, "dropout": 0.1, "backbone_width": 16,
                   "backbone_norm": "batch"},
        "optim": {"lr": 3e-4, "lr_backbone": 3e-4, "weight_decay": 1e-4, "grad_clip_norm": 10.0,
                  "warmup_steps": 100, "schedule": "cosine"},
        "data": {"samples_per_episode": 4, "val_fraction": 0.1, "cache_images": True,
                 "augment": {"channel_permutation": 0.5}},
        "epochs": 200,
        "batch_size": 16,
    }


#: preset name -> builder of its override dict (applied onto TrainConfig defaults).
PRESETS = {"paper": _paper, "small": _small}

#: Table I rows -> overrides.
ABLATIONS: dict[str, dict[str, Any]] = {
    "no_vision": {"policy.use_vision": False},
    "no_tactile": {"policy.use_tactile": False},
    "no_centre_loss": {"loss.use_centre_loss": False},
    "no_task_loss": {"policy.use_completion_head": False},
    "joint_space": {"policy.state_space": "joint"},
}


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        child = node.setdefault(p, {})
        if not isinstance(child, dict):
            raise ConfigError(key, value, f"{p!r} is not a section")
        node = child
    node[parts[-1]] = value


def apply_overrides(config: TrainConfig, overrides: dict[str, Any]) -> TrainConfig:
    """A new config with dotted-key overrides applied (``{"policy.d_model": 256}``).

    Raises:
        ConfigError: an unknown key or an invalid value (names the field).
    """
    data = config.model_dump()
    for key, value in overrides.items():
        _set_dotted(data, key, value)
    return build_config(TrainConfig, data)


def preset(name: str, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """The ``paper`` or ``small`` TrainConfig, with optional dotted-key overrides.

    Raises:
        ConfigError: unknown preset name, unknown key or invalid value.
    """
    if name not in PRESETS:
        raise ConfigError("config", name, f"unknown preset, expected one of {sorted(PRESETS)}")
    base = build_config(TrainConfig, copy.deepcopy(PRESETS[name]()))
    return apply_overrides(base, overrides or {}) if overrides else base
