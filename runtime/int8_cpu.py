"""Whether this CPU's int8 kernels are exact for a model's weights, and what the runtime does if not.

onnxruntime's fast int8 kernels (MLAS, u8 activations x s8 weights) differ by instruction set:

- x86 with VNNI (``avx512_vnni``, ``avx_vnni``): ``VPDPBUSD`` multiplies and adds into int32: exact;
- Arm (the Jetson's cores): ``SDOT``/``UDOT`` or widening multiplies into int32: exact;
- x86 without VNNI (AVX2, AVX-512 without VNNI): ``VPMADDUBSW`` adds each *pair* of u8 x s8
  products into a saturating int16 before widening. With 8-bit weights a pair reaches
  ``2 * 255 * 127 = 64770 > 32767`` and is clipped; with 7-bit weights (``|w| <= 64``,
  onnxruntime's ``reduce_range``) it is at most ``2 * 255 * 64 = 32640 <= 32767``: exact.

So a file with 7-bit weights gives the same integer results on every CPU; one with 8-bit weights
only where the products are exact. On x86 without VNNI onnxruntime has an exact, slower path
for those: session option ``session.x64quantprecision = 1`` rewrites each s8 weight tensor with
values outside ``[-64, 64]`` to u8 (``w + 128``, zero point too) so the u8 x u8 kernels, which
widen to int16 before multiplying, run it; tensors within ``[-64, 64]`` are left alone, so the
option changes nothing for 7-bit weights. :func:`int8_kernel_plan` turns it on for 8-bit
weights on such a CPU (with a warning: the fast path is lost) instead of refusing the file.
"""
from __future__ import annotations

import dataclasses
import platform
from collections.abc import Iterable
from pathlib import Path
from typing import Any

__all__ = ["VNNI_FLAGS", "X86_MACHINES", "SATURATION_FREE_WEIGHT_BITS", "WEIGHT_BITS_TARGETS",
           "EXACT_KERNELS_CONFIG_KEY", "CpuInt8", "read_cpu_flags", "cpu_int8", "Int8KernelPlan",
           "int8_kernel_plan"]

#: ``/proc/cpuinfo`` flags of the x86 int8 dot-product instructions that accumulate into int32.
VNNI_FLAGS: tuple[str, ...] = ("avx512_vnni", "avx_vnni")
#: ``platform.machine()`` names of x86 CPUs.
X86_MACHINES: frozenset[str] = frozenset({"x86_64", "amd64", "i386", "i486", "i586", "i686", "x86"})
#: The widest weights (symmetric, ``|w| <= 2**(bits - 1)``) whose u8 x s8 pair sums fit int16.
SATURATION_FREE_WEIGHT_BITS = 7
#: What an int8 file may run on, by its weights' bit width (recorded in its metadata).
WEIGHT_BITS_TARGETS: dict[int, str] = {7: "any (x86 with or without VNNI, Arm)", 8: "x86 with VNNI, Arm"}
#: onnxruntime session config key of its exact u8 x u8 kernels on x86 (``kOrtSessionOptionsAvx2PrecisionMode``).
EXACT_KERNELS_CONFIG_KEY = "session.x64quantprecision"


@dataclasses.dataclass(frozen=True)
class CpuInt8:
    """The facts about a CPU that decide whether u8 x s8 int8 products are exact.

    Attributes:
        arch: ``platform.machine()`` (``x86_64``, ``aarch64``...).
        vnni: the CPU has an x86 VNNI flag (:data:`VNNI_FLAGS`); False elsewhere.
        flags_known: the CPU flags could be read (an x86 CPU whose flags are unknown counts as
            without VNNI: the safe assumption).
    """

    arch: str
    vnni: bool
    flags_known: bool = True

    @property
    def x86(self) -> bool:
        """An x86 CPU (where the u8 x s8 fast path may saturate)."""
        return self.arch.lower() in X86_MACHINES

    @property
    def exact_8bit_weights(self) -> bool:
        """onnxruntime's fast u8 x s8 kernels are exact for 8-bit weights here (Arm, x86 with VNNI)."""
        return not self.x86 or self.vnni

    def describe(self) -> str:
        """``x86_64 without VNNI``, ``x86_64 with VNNI``, ``aarch64``."""
        if not self.x86:
            return self.arch
        if not self.flags_known:
            return f"{self.arch} (CPU flags unreadable: taken as without VNNI)"
        return f"{self.arch} {'with' if self.vnni else 'without'} VNNI"


def read_cpu_flags(cpuinfo: str | Path = "/proc/cpuinfo") -> set[str] | None:
    """The first ``flags`` line of ``cpuinfo`` as a set, None when it cannot be read (not Linux)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "flags":
            return set(value.split())
    return None


def cpu_int8(flags: Iterable[str] | str | None = None, arch: str | None = None,
             cpuinfo: str | Path = "/proc/cpuinfo") -> CpuInt8:
    """This CPU's :class:`CpuInt8`, or the one described by ``flags`` and ``arch`` (for tests).

    Args:
        flags: CPU flags (a ``/proc/cpuinfo`` flags string or an iterable); None reads ``cpuinfo``.
        arch: ``platform.machine()`` name; None uses this machine's.
        cpuinfo: where the flags are read from when ``flags`` is None.
    """
    arch = arch if arch is not None else platform.machine()
    if flags is None:
        found = read_cpu_flags(cpuinfo)
    else:
        found = set(flags.split()) if isinstance(flags, str) else set(flags)
    known = found is not None
    x86 = arch.lower() in X86_MACHINES
    return CpuInt8(arch=arch, vnni=x86 and known and any(f in found for f in VNNI_FLAGS), flags_known=known)


@dataclasses.dataclass(frozen=True)
class Int8KernelPlan:
    """How an int8 model is run on a CPU.

    Attributes:
        exact_kernels: set :data:`EXACT_KERNELS_CONFIG_KEY` (8-bit, or unrecorded, weights on x86 without VNNI).
        warning: why, for the log (None when the fast kernels are exact for this file here).
    """

    exact_kernels: bool = False
    warning: str | None = None


def int8_kernel_plan(precision: str, quantization: Any, cpu: CpuInt8, source: str = "<model>") -> Int8KernelPlan:
    """Whether ``onnxruntime`` needs its exact int8 kernels for this model on ``cpu``.

    Args:
        precision: the model's ``export.precision``.
        quantization: its ``export.quantization`` record (None for fp32/fp16 and for int8 files
            written before the record existed, whose weights are taken as 8-bit: that export's default).
        cpu: from :func:`cpu_int8`.
        source: the file, for the message.
    """
    if precision != "int8" or cpu.exact_8bit_weights:
        return Int8KernelPlan()
    bits = getattr(quantization, "weight_bits", None)
    if bits is not None and bits <= SATURATION_FREE_WEIGHT_BITS:
        return Int8KernelPlan()
    made_for = (f"has {bits}-bit weights, made for {WEIGHT_BITS_TARGETS.get(bits, 'x86 with VNNI, Arm')}"
                if bits is not None else "does not record its weights' bit width (an export before the "
                "record, whose default was 8-bit weights for x86 with VNNI and Arm)")
    return Int8KernelPlan(exact_kernels=True, warning=(
        f"int8 model {source!r} {made_for}; this CPU is {cpu.describe()}, where onnxruntime's fast u8 x s8 "
        f"kernels saturate such weights, so its exact, slower u8 x u8 kernels run it "
        f"({EXACT_KERNELS_CONFIG_KEY}=1). For the fast path here, re-export with 7-bit weights "
        f"(`vitac export --int8 --int8-weights 7bit`, the default)"))
