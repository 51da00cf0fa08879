"""The on-robot policy: an exported ONNX file run with onnxruntime (torch-free).

:class:`OnnxPolicy` loads a file written by ``vitac export``, validates its schema and
metadata (:mod:`vitac.runtime.model_metadata`), exposes the preprocessing settings and the
element names to the controller, and maps one observation to a chunk of ``k`` actions and
completion indices (paper section IV-C: ``pi(a_hat_{t:t+k} | o_t)`` plus the completion branch
``I_hat_{t:t+k}``, eq. 10). The CVAE encoder is not in the file: inference uses ``z = 0``.

Everything numeric lives in the graph (DESIGN.md "The ONNX contract"): the runtime feeds the
state in raw units and the images as RGB uint8 ``(H, W, 3)`` already cropped/resized by
:class:`~vitac.runtime.preprocessing.ImagePreprocessing` (settings in :attr:`OnnxPolicy.preprocessing`);
scaling, ImageNet normalisation, NHWC->NCHW, state normalisation and action de-normalisation
are graph nodes. Predicted quaternions are *not* renormalised here: that is the
controller's job (:func:`vitac.runtime.spaces.split_cartesian`), as is the non-finite check.

Execution providers come from :class:`OnnxPolicyConfig` in order of preference
(TensorRT with fp16 and an engine cache -> CUDA -> CPU). The first one listed is the one
asked for; the others are fallbacks, used only when ``allow_fallback`` is set. The provider
that actually runs is checked after the session is built (onnxruntime silently drops a
provider whose libraries fail to load) and logged. Whatever ``allow_fallback`` says, the
listed providers that are available all go to the session, because onnxruntime assigns
each *node* to the first provider that can run it (TensorRT leaves a few shape ops to
CUDA/CPU); ``allow_fallback`` decides whether the *model* may run on another provider than
the first. TensorRT gets a batch-1 optimisation profile (what the controller runs), so a
dynamic-batch file builds one engine, cached in ``trt_engine_cache_dir`` across loads.

An int8 file's fast CPU kernels are exact for its weights everywhere when they are 7-bit (the
export default) and only on Arm and x86 with VNNI when they are 8-bit; an 8-bit file on x86
without VNNI is run on onnxruntime's exact u8 x u8 kernels instead, with a warning
(:mod:`vitac.runtime.int8_cpu`; :attr:`OnnxPolicy.int8_exact_kernels`).

``predict`` may be called from any one thread at a time per policy (the controller's
inference thread); onnxruntime releases the GIL while it runs.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from vitac.runtime.config import ConfigModel
from vitac.runtime.errors import InputError, ModelError, describe_array
from vitac.runtime.int8_cpu import EXACT_KERNELS_CONFIG_KEY, cpu_int8, int8_kernel_plan
from vitac.runtime.model_metadata import (CAMERA_NAMES, ModelMetadata, OnnxHeader, parse_metadata_props,
                                         read_onnx_header)
from vitac.runtime.policy_base import Policy, PolicyOutput
from vitac.runtime.spaces import STATE_DIM

__all__ = ["PROVIDER_NAMES", "OnnxPolicyConfig", "ModelFileError", "ProviderUnavailableError",
           "OnnxPolicy", "load_model_metadata"]

_log = logging.getLogger(__name__)

#: config name -> onnxruntime execution provider.
PROVIDER_NAMES: dict[str, str] = {
    "tensorrt": "TensorrtExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "cpu": "CPUExecutionProvider",
}
_GRAPH_OPT = {"disable": "ORT_DISABLE_ALL", "basic": "ORT_ENABLE_BASIC",
              "extended": "ORT_ENABLE_EXTENDED", "all": "ORT_ENABLE_ALL"}


class OnnxPolicyConfig(ConfigModel):
    """How to run an exported policy.

    Attributes:
        providers: execution providers in order of preference; the first is the one wanted.
        allow_fallback: use a later provider when an earlier one is missing or fails to load
            (logged as a warning); when False, the first provider must be the one that runs.
        intra_op_threads: threads inside an operator (0 = onnxruntime's default: one per core).
        inter_op_threads: threads across operators (the graph is sequential; 1 is right).
        graph_optimization: onnxruntime graph optimisation level.
        trt_fp16: let TensorRT build fp16 kernels (inputs/outputs stay float32/uint8).
        trt_engine_cache_dir: where TensorRT keeps built engines (the first build takes
            minutes on a Jetson; None = no cache, rebuilt at every load).
        trt_workspace_bytes: TensorRT builder workspace [bytes].
        device_id: GPU index for CUDA/TensorRT.
        warmup_runs: inferences run at load so the first real call is not the slow one.
        profile_prefix: write onnxruntime's JSON profile with this prefix (None = off).
    """

    providers: list[Literal["tensorrt", "cuda", "cpu"]] = Field(
        default_factory=lambda: ["tensorrt", "cuda", "cpu"], min_length=1)
    allow_fallback: bool = True
    intra_op_threads: int = Field(0, ge=0)
    inter_op_threads: int = Field(1, ge=0)
    graph_optimization: Literal["disable", "basic", "extended", "all"] = "all"
    trt_fp16: bool = True
    trt_engine_cache_dir: Path | None = None
    trt_workspace_bytes: int = Field(2 << 30, gt=0)
    device_id: int = Field(0, ge=0)
    warmup_runs: int = Field(2, ge=0)
    profile_prefix: str | None = None


class ModelFileError(ModelError):
    """The model file is missing, unreadable or not ONNX.

    Attributes:
        path: the file.
        reason: what is wrong with it.
    """

    def __init__(self, path: str | Path, reason: str):
        self.path, self.reason = Path(path), reason
        super().__init__(f"model {str(path)!r}: {reason}")


class ProviderUnavailableError(ModelError):
    """The wanted execution provider cannot run and fallback is not allowed.

    Attributes:
        provider: the config name asked for (``tensorrt``).
        available: onnxruntime providers this install offers.
    """

    def __init__(self, provider: str, available: list[str], detail: str = ""):
        self.provider, self.available = provider, available
        super().__init__(
            f"execution provider {provider!r} ({PROVIDER_NAMES[provider]}) is not available"
            f"{': ' + detail if detail else ''}; this onnxruntime offers {available}. "
            f"Install the matching onnxruntime build, or set allow_fallback: true")


def _read_model_bytes(path: Path) -> bytes:
    if not path.exists():
        raise ModelFileError(path, "file does not exist")
    if not path.is_file():
        raise ModelFileError(path, "not a regular file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ModelFileError(path, f"cannot read: {exc}") from None
    if len(data) == 0:
        raise ModelFileError(path, "file is empty")
    return data


def _session_options(config: OnnxPolicyConfig, exact_int8: bool = False):
    """onnxruntime session options from ``config``; ``exact_int8`` sets :data:`EXACT_KERNELS_CONFIG_KEY`."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = config.intra_op_threads
    opts.inter_op_num_threads = config.inter_op_threads
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = getattr(ort.GraphOptimizationLevel, _GRAPH_OPT[config.graph_optimization])
    opts.log_severity_level = 3  # errors only; our own log says which provider runs
    if config.profile_prefix:
        opts.enable_profiling = True
        opts.profile_file_prefix = config.profile_prefix
    if exact_int8:
        opts.add_session_config_entry(EXACT_KERNELS_CONFIG_KEY, "1")
    return opts


def _provider_list(config: OnnxPolicyConfig, metadata: ModelMetadata) -> list[tuple[str, dict[str, Any]]]:
    """The (provider, options) list handed to onnxruntime, after the availability check."""
    import onnxruntime as ort

    available = ort.get_available_providers()
    wanted = list(dict.fromkeys(config.providers))
    first = wanted[0]
    if PROVIDER_NAMES[first] not in available and not config.allow_fallback:
        raise ProviderUnavailableError(first, available)
    out = []
    for name in wanted:
        ep = PROVIDER_NAMES[name]
        if ep not in available:
            _log.warning("execution provider %s not in this onnxruntime (%s); skipping", ep, available)
            continue
        opts: dict[str, Any] = {}
        if name == "tensorrt":
            shapes = ",".join([f"state:1x{STATE_DIM}"] + [
                f"{c}:1x{metadata.cameras[c].height}x{metadata.cameras[c].width}x3" for c in CAMERA_NAMES])
            opts = {"device_id": config.device_id, "trt_fp16_enable": config.trt_fp16,
                    "trt_max_workspace_size": config.trt_workspace_bytes,
                    # batch 1 is what the controller runs; pinning the profile avoids rebuilds
                    "trt_profile_min_shapes": shapes, "trt_profile_opt_shapes": shapes,
                    "trt_profile_max_shapes": shapes}
            if config.trt_engine_cache_dir is not None:
                cache = Path(config.trt_engine_cache_dir)
                cache.mkdir(parents=True, exist_ok=True)
                opts.update(trt_engine_cache_enable=True, trt_engine_cache_path=str(cache),
                            trt_timing_cache_enable=True, trt_timing_cache_path=str(cache))
        elif name == "cuda":
            opts = {"device_id": config.device_id}
        out.append((ep, opts))
    if not out:
        raise ProviderUnavailableError(first, available, "none of the configured providers is available")
    return out


def load_model_metadata(path: str | Path) -> tuple[ModelMetadata, OnnxHeader]:
    """Read and validate the metadata of a model file without building an inference session.

    Returns:
        ``(metadata, header)``; the header has the IR version, opsets and raw ``metadata_props``.

    Raises:
        ModelFileError: missing file, not ONNX.
        UnknownSchemaError, MetadataError: see :func:`~vitac.runtime.model_metadata.parse_metadata_props`.
    """
    path = Path(path)
    data = _read_model_bytes(path)
    try:
        header = read_onnx_header(data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ModelFileError(path, f"not an ONNX file ({exc})") from None
    return parse_metadata_props(header.metadata_props, str(path)), header


class OnnxPolicy(Policy):
    """An exported ViTac-Tracing policy run with onnxruntime.

    Build with :meth:`load`. Attributes after loading:

    - ``metadata``: the ``vitac_metadata`` document as a dict; ``model_metadata`` the validated model.
    - ``preprocessing``: camera (``top``, ``tactile``) -> ``ImagePreprocessing``.
    - ``state_names`` / ``action_names``: the 16 element names; ``state_space``, ``chunk_size``, ``fps``.
    - ``providers``: the onnxruntime providers of the session, the one running first.
    - ``int8_exact_kernels``: an int8 file runs on onnxruntime's exact u8 x u8 CPU kernels
      (8-bit weights on x86 without VNNI; :mod:`vitac.runtime.int8_cpu`).
    """

    def __init__(self, session: Any, metadata: ModelMetadata, path: Path, config: OnnxPolicyConfig,
                 int8_exact_kernels: bool = False):
        """Wrap a built session; use :meth:`load` instead."""
        from vitac.runtime.preprocessing import ImagePreprocessing

        self._session, self.model_metadata, self.path, self.config = session, metadata, path, config
        self.int8_exact_kernels = int8_exact_kernels
        self.metadata: dict[str, Any] = metadata.model_dump(mode="json")
        self.state_space = metadata.state_space
        self.chunk_size = metadata.chunk_size
        self.fps = metadata.fps
        self.stop_rule = metadata.stop_rule
        self.state_names: tuple[str, ...] = tuple(metadata.state_names)
        self.action_names: tuple[str, ...] = tuple(metadata.action_names)
        self.preprocessing: dict[str, ImagePreprocessing] = {
            c: ImagePreprocessing.model_validate(metadata.cameras[c].preprocessing) for c in CAMERA_NAMES}
        self.image_shapes: dict[str, tuple[int, int, int]] = {
            c: (metadata.cameras[c].height, metadata.cameras[c].width, 3) for c in CAMERA_NAMES}
        self.providers: list[str] = list(session.get_providers())
        self._check_graph_io()

    # ----------------------------------------------------------------- building
    @classmethod
    def load(cls, path: str | Path, config: OnnxPolicyConfig | None = None) -> "OnnxPolicy":
        """Load, validate and warm up an exported model.

        Args:
            path: the ``.onnx`` file written by ``vitac export``.
            config: providers, threads, optimisation; defaults to :class:`OnnxPolicyConfig`.

        Raises:
            ModelFileError: missing file, not ONNX.
            UnknownSchemaError: unknown or absent schema version.
            MetadataError: a metadata key missing or invalid (named in the message).
            ProviderUnavailableError: the wanted provider cannot run and fallback is off.
            ModelError: the graph's inputs/outputs do not follow the ONNX contract.
        """
        import onnxruntime as ort

        config = config or OnnxPolicyConfig()
        path = Path(path)
        metadata, _ = load_model_metadata(path)
        providers = _provider_list(config, metadata)
        plan = int8_kernel_plan(metadata.export.precision, metadata.export.quantization, cpu_int8(), str(path))
        if plan.warning:
            _log.warning("%s", plan.warning)
        try:
            session = ort.InferenceSession(str(path), sess_options=_session_options(config, plan.exact_kernels),
                                           providers=[p for p, _ in providers],
                                           provider_options=[o for _, o in providers])
        except Exception as exc:  # onnxruntime raises its own Fail/InvalidGraph types
            raise ModelFileError(path, f"onnxruntime cannot load it: {str(exc)[:300]}") from None
        running = session.get_providers()[0]
        wanted = PROVIDER_NAMES[config.providers[0]]
        if running != wanted:
            if not config.allow_fallback:
                raise ProviderUnavailableError(config.providers[0], ort.get_available_providers(),
                                               f"onnxruntime could not initialise it and fell back to {running}")
            _log.warning("model %s: wanted %s, running on %s (fallback allowed)", path.name, wanted, running)
        policy = cls(session, metadata, path, config, int8_exact_kernels=plan.exact_kernels)
        t0 = time.perf_counter()
        policy.warm_up(config.warmup_runs)
        _log.info("model %s: %s, %s space, chunk %d at %g Hz, running on %s (session providers %s); "
                  "warm-up %d runs in %.0f ms", path.name, metadata.export.precision, metadata.state_space,
                  metadata.chunk_size, metadata.fps, running, policy.providers, config.warmup_runs,
                  (time.perf_counter() - t0) * 1e3)
        return policy

    def _check_graph_io(self) -> None:
        ins = {i.name: i for i in self._session.get_inputs()}
        outs = {o.name for o in self._session.get_outputs()}
        need_in = {"state": "tensor(float)", "top": "tensor(uint8)", "tactile": "tensor(uint8)"}
        for name, typ in need_in.items():
            if name not in ins:
                raise ModelFileError(self.path, f"graph has no input {name!r} (inputs: {sorted(ins)})")
            if ins[name].type != typ:
                raise ModelFileError(self.path, f"graph input {name!r} is {ins[name].type}, expected {typ}")
        for name in ("actions", "completion"):
            if name not in outs:
                raise ModelFileError(self.path, f"graph has no output {name!r} (outputs: {sorted(outs)})")

    def warm_up(self, runs: int = 1) -> None:
        """Run ``runs`` inferences on a neutral observation (first-call allocations, TensorRT build)."""
        if runs <= 0:
            return
        mean = np.asarray(self.model_metadata.normalisation.state_mean, dtype=np.float32)
        images = {c: np.zeros(self.image_shapes[c], np.uint8) for c in CAMERA_NAMES}
        for _ in range(runs):
            self.predict(mean, images["top"], images["tactile"])

    # ---------------------------------------------------------------- inference
    def _check_inputs(self, state: np.ndarray, top: np.ndarray, tactile: np.ndarray, batched: bool):
        lead = "(B, " if batched else "("
        s = np.asarray(state)
        if s.shape[-1:] != (STATE_DIM,) or s.ndim != (2 if batched else 1) or s.dtype.kind not in "fiu":
            raise InputError("state", f"float {lead}{STATE_DIM}) in raw units", describe_array(s))
        s = s.astype(np.float32, copy=False)
        if not np.all(np.isfinite(s)):
            raise InputError("state", "finite values", f"non-finite at {np.flatnonzero(~np.isfinite(s)).tolist()}")
        images = []
        for name, img in (("top", top), ("tactile", tactile)):
            h, w, _ = self.image_shapes[name]
            a = np.asarray(img)
            shape_ok = a.shape[-3:] == (h, w, 3) and a.ndim == (4 if batched else 3)
            if a.dtype != np.uint8 or not shape_ok:
                raise InputError(name, f"RGB uint8 {lead}{h}, {w}, 3) (preprocess with policy.preprocessing"
                                       f"[{name!r}].apply)", describe_array(a))
            images.append(np.ascontiguousarray(a))
        if batched and not (s.shape[0] == images[0].shape[0] == images[1].shape[0]):
            raise InputError("batch", "state, top and tactile with the same batch size",
                             f"{s.shape[0]}, {images[0].shape[0]}, {images[1].shape[0]}")
        return np.ascontiguousarray(s), images[0], images[1]

    def predict_batch(self, state: np.ndarray, top: np.ndarray, tactile: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Run a batch.

        Args:
            state: (B, 16) raw units.
            top: RGB uint8 (B, H, W, 3), preprocessed.
            tactile: RGB uint8 (B, H, W, 3), preprocessed.

        Returns:
            ``actions`` float32 (B, k, 16) raw units and ``completion`` float32 (B, k).

        Raises:
            InputError: a wrong dtype, shape, or non-finite state.
        """
        s, t, c = self._check_inputs(state, top, tactile, batched=True)
        actions, completion = self._session.run(["actions", "completion"], {"state": s, "top": t, "tactile": c})
        return actions, completion

    def predict(self, state: np.ndarray, top: np.ndarray, tactile: np.ndarray) -> PolicyOutput:
        """Predict one chunk (paper section IV-C, ``z = 0``).

        Args:
            state: (16,) in raw units of :attr:`state_space` ([m] and unit quaternions
                ``qw qx qy qz`` for cartesian, [rad] for joint; grippers [m]).
            top: RGB uint8 (H, W, 3), already preprocessed with ``preprocessing["top"]``.
            tactile: RGB uint8 (H, W, 3), already preprocessed with ``preprocessing["tactile"]``.

        Returns:
            :class:`PolicyOutput` with ``actions`` float32 (k, 16) in raw units (quaternions
            not renormalised) and ``completion`` float32 (k,).

        Raises:
            InputError: a wrong dtype, shape, or non-finite state.
        """
        s, t, c = self._check_inputs(state, top, tactile, batched=False)
        actions, completion = self._session.run(
            ["actions", "completion"], {"state": s[None], "top": t[None], "tactile": c[None]})
        return PolicyOutput(actions=actions[0], completion=completion[0])

    def end_profiling(self) -> str | None:
        """Stop onnxruntime's profiler and return the JSON file it wrote (None when off)."""
        return self._session.end_profiling() if self.config.profile_prefix else None
