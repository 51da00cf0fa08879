"""The train bench: the real optimiser step per variant, the data path, and LeRobot's baseline run live."""
from __future__ import annotations

import sys
import textwrap

import pytest
import torch

from vitac.train import bench, bench_lerobot
from vitac.train.transformer import TransformerEncoder

from train_fixtures import tiny_config


def test_measure_returns_one_rate_per_repeat():
    """_measure gives `repeats` positive finite samples/s figures."""
    rates = bench._measure(tiny_config(), repeats=2, warmup=1)
    assert len(rates) == 2 and all(r > 0 for r in rates)


def test_quick_run_reports_each_eager_variant_the_data_path_and_a_marked_quoted_baseline(monkeypatch):
    """Every eager variant gets samples/s and ratios; --quick skips compile and LeRobot, and says the baseline is quoted."""
    monkeypatch.setattr(bench, "preset", lambda name: tiny_config())
    report = bench.run(bench.BenchOptions(quick=True, repeats=1))
    names = {r["name"]: r for r in report.results}
    for v in ("before", "eager", "eager_nchw", "eager_foreach"):
        assert names[f"{v}_96"]["unit"] == "samples/s" and names[f"{v}_96"]["median"] > 0
        assert names[f"{v}_vs_lerobot"]["unit"] == "x"
    assert "compiled_96" not in names
    assert names["data_path_per_batch"]["unit"] == "ms" and names["data_path_per_batch"]["median"] > 0
    assert [b["source"] for b in report.baselines] == [bench.QUOTED_SOURCE]
    assert report.config["lerobot_environment"] == "skipped under --quick"


def _tool(tmp_path, body: str):
    script = tmp_path / "tool.py"
    script.write_text(textwrap.dedent(body))
    return bench_lerobot.LeRobotEnvironment(python=sys.executable, script=script)


def test_lerobot_run_passes_the_shapes_and_reads_the_tools_json(tmp_path):
    """The tool gets image size, train mode, batch and repeats, and its JSON result comes back."""
    env = _tool(tmp_path, """
        import json, sys
        a = sys.argv[1:]
        assert a[a.index("--mode") + 1] == "train"
        rate = float(a[a.index("--image-size") + 1]) + float(a[a.index("--batch") + 1]) / 100
        print("a log line")
        print(json.dumps({"machine": {"torch": "2.9.1"},
                          "results": [{"name": "lerobot_act_train", "unit": "samples/s", "median": rate,
                                       "n": int(a[a.index("--repeats") + 1])}]}))
    """)
    r = bench_lerobot.run_lerobot_act(env, image_size=96, batch=8, repeats=3)
    assert r["median"] == pytest.approx(96.08) and r["n"] == 3 and r["torch"] == "2.9.1"


def test_a_failing_lerobot_run_is_an_error_with_its_message(tmp_path):
    env = _tool(tmp_path, """
        import sys
        sys.exit("ModuleNotFoundError: No module named 'lerobot'")
    """)
    with pytest.raises(bench_lerobot.LeRobotBaselineError, match="No module named 'lerobot'"):
        bench_lerobot.run_lerobot_act(env, image_size=96, batch=8, repeats=1)


def test_lerobot_is_not_found_without_an_interpreter(tmp_path, monkeypatch):
    monkeypatch.setenv("VITAC_LEROBOT_PYTHON", str(tmp_path / "missing" / "python"))
    env, why = bench_lerobot.find_lerobot()
    assert env is None and "no LeRobot interpreter" in why


@pytest.mark.parametrize("pre_norm", [False, True])
def test_encoder_first_rows_only_equal_the_full_layers_rows_and_gradients(pre_norm):
    """n_out=1 (what the CVAE encoder asks for) is the full encoder's first row, value and gradient."""
    torch.manual_seed(0)
    enc = TransformerEncoder(3, 32, 4, 64, 0.0, pre_norm).double()
    x = torch.randn(2, 9, 32, dtype=torch.float64, requires_grad=True)
    pos = torch.randn(1, 9, 32, dtype=torch.float64)
    keep = torch.rand(2, 9) > 0.3
    keep[:, 0] = True
    full, part = enc(x, pos, keep)[:, :1], enc(x, pos, keep, n_out=1)
    assert part.shape == (2, 1, 32)
    torch.testing.assert_close(part, full, rtol=0, atol=1e-12)
    g_full, = torch.autograd.grad(full.square().sum(), x)
    g_part, = torch.autograd.grad(part.square().sum(), x)
    torch.testing.assert_close(g_part, g_full, rtol=0, atol=1e-12)
