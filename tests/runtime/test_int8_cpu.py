"""int8 portability: CPU feature detection and the kernel plan, for described CPUs (never this machine's)."""
from __future__ import annotations

import pytest

from vitac.runtime.int8_cpu import (EXACT_KERNELS_CONFIG_KEY, WEIGHT_BITS_TARGETS, cpu_int8, int8_kernel_plan,
                                    read_cpu_flags)
from vitac.runtime.model_metadata import QuantizationInfo

AVX2 = "fpu sse4_1 sse4_2 avx avx2 fma f16c"
AVX512_NO_VNNI = AVX2 + " avx512f avx512bw avx512vl avx512dq"
AVX512_VNNI = AVX512_NO_VNNI + " avx512_vnni"
AVX_VNNI = AVX2 + " avx_vnni"

CPUS = {
    "x86 AVX2": cpu_int8(AVX2, "x86_64"),
    "x86 AVX-512 without VNNI": cpu_int8(AVX512_NO_VNNI, "x86_64"),
    "x86 AVX-512 VNNI": cpu_int8(AVX512_VNNI, "x86_64"),
    "x86 AVX-VNNI": cpu_int8(AVX_VNNI.split(), "AMD64"),
    "Arm (Jetson)": cpu_int8("fp asimd asimddp i8mm", "aarch64"),
}
SATURATING = {"x86 AVX2", "x86 AVX-512 without VNNI"}


def _q(bits: int) -> QuantizationInfo:
    return QuantizationInfo(weight_bits=bits, targets=WEIGHT_BITS_TARGETS[bits], ops="mixed", calibration_frames=24)


@pytest.mark.parametrize("name", sorted(CPUS))
def test_vnni_decides_exactness_on_x86_and_arm_is_always_exact(name):
    """8-bit weights are exact with x86 VNNI and on Arm; not on AVX2 nor AVX-512 without VNNI."""
    cpu = CPUS[name]
    assert cpu.exact_8bit_weights is (name not in SATURATING)
    assert cpu.x86 is name.startswith("x86")
    assert ("without VNNI" in cpu.describe()) is (name in SATURATING)


def test_unreadable_x86_flags_count_as_without_vnni(tmp_path):
    """An x86 CPU whose flags cannot be read is taken as saturating (the safe assumption); Arm stays exact."""
    cpu = cpu_int8(arch="x86_64", cpuinfo=tmp_path / "no-cpuinfo")
    assert not cpu.flags_known and not cpu.vnni and not cpu.exact_8bit_weights
    assert "unreadable" in cpu.describe()
    assert cpu_int8(arch="aarch64", cpuinfo=tmp_path / "no-cpuinfo").exact_8bit_weights


def test_cpuinfo_flags_line_is_parsed(tmp_path):
    """The first `flags` line of a cpuinfo file is read as a set; an Arm cpuinfo (`Features`) has none."""
    x86 = tmp_path / "x86"
    x86.write_text("processor\t: 0\nmodel name\t: AMD EPYC\nflags\t\t: fpu avx2 fma\n\nprocessor\t: 1\n"
                   "flags\t\t: fpu avx2 fma avx512_vnni\n")
    assert read_cpu_flags(x86) == {"fpu", "avx2", "fma"}
    vnni = tmp_path / "vnni"
    vnni.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_vnni\n")
    assert cpu_int8(arch="x86_64", cpuinfo=vnni).vnni and not cpu_int8(arch="x86_64", cpuinfo=x86).vnni
    arm = tmp_path / "arm"
    arm.write_text("processor\t: 0\nFeatures\t: fp asimd asimddp\n")
    assert read_cpu_flags(arm) is None


@pytest.mark.parametrize("name", sorted(CPUS))
def test_7bit_weights_need_nothing_anywhere(name):
    """A 7-bit int8 file (the export default) runs on the fast kernels on every CPU, without a warning."""
    plan = int8_kernel_plan("int8", _q(7), CPUS[name], "m.onnx")
    assert not plan.exact_kernels and plan.warning is None


@pytest.mark.parametrize("name", sorted(CPUS))
def test_8bit_weights_take_the_exact_kernels_only_where_the_fast_ones_saturate(name):
    """8-bit weights: exact kernels and a warning naming file, targets, CPU and fix on saturating x86 only."""
    plan = int8_kernel_plan("int8", _q(8), CPUS[name], "m.onnx")
    assert plan.exact_kernels is (name in SATURATING)
    if name in SATURATING:
        for text in ("'m.onnx'", "8-bit weights", "x86 with VNNI, Arm", "x86_64 without VNNI",
                     EXACT_KERNELS_CONFIG_KEY, "--int8-weights 7bit"):
            assert text in plan.warning
    else:
        assert plan.warning is None


def test_an_int8_file_without_the_record_is_taken_as_8bit():
    """An older int8 file (no export.quantization) runs exactly on saturating x86 and fast elsewhere."""
    plan = int8_kernel_plan("int8", None, CPUS["x86 AVX2"], "old.onnx")
    assert plan.exact_kernels and "does not record" in plan.warning
    assert not int8_kernel_plan("int8", None, CPUS["Arm (Jetson)"]).exact_kernels


@pytest.mark.parametrize("precision", ["fp32", "fp16"])
def test_float_files_need_nothing(precision):
    """fp32 and fp16 files are not int8: no plan on any CPU."""
    assert not int8_kernel_plan(precision, None, CPUS["x86 AVX2"]).exact_kernels
