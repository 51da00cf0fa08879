"""``vitac bench stop``: where a trace stops relative to the object's end, with and without the fixes.

Two defects moved the stop (issue "real-robot bring-up", paper section IV-C for the rule):

- **stale stop**: the completion the stop rule read came from the chunk being executed,
  predicted from an observation up to a chunk (1 s) old;
- **uncompensated capture delay**: frames were stamped on arrival, so a camera's latency
  made every chunk start later than the picture it was predicted from.

The bench runs the closed-loop evaluation in the simulator (simulated clock, the bundled
policy or ``--model``, same seeds for every variant) with the cameras delayed by 0 and
``DELAY_S`` and four variants (without a delay the stamps agree, so two):

======================  ==================  =====================
variant                 stop completion     frame timestamps
======================  ==================  =====================
``before``              executed chunk      arrival (delay hidden)
``fresh stop``          newest inference    arrival
``capture stamps``      executed chunk      capture (compensated)
``both`` (default)      newest inference    capture
======================  ==================  =====================

Figures per delay and variant: the stop position error ``|s_T - L|`` (final contact arc
length minus the object's length; median and p90 [mm]) over the trials still holding the
object at the end, the mean signed error [mm] (negative = short of the end), and the
success / over-tracing / early-stop counts. Tests never assert on them.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from vitac.runtime.bench import BenchOptions, BenchReport, figure, summarise
from vitac.runtime.evaluation.config import EvalConfig
from vitac.runtime.evaluation.run import run_evaluation

__all__ = ["run", "VARIANTS", "DELAY_S"]

#: camera delay of the delayed runs [s]: a typical USB camera's exposure-to-arrival time
DELAY_S = 0.1

#: variant -> (ControllerConfig overrides, SimConfig overrides)
VARIANTS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "before": ({"stop_prediction": "chunk"}, {"camera_stamp": "arrival"}),
    "fresh stop": ({"stop_prediction": "freshest"}, {"camera_stamp": "arrival"}),
    "capture stamps": ({"stop_prediction": "chunk"}, {"camera_stamp": "capture"}),
    "both": ({"stop_prediction": "freshest"}, {"camera_stamp": "capture"}),
}


def _figures(prefix: str, trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    held = [t for t in trials if t.get("end_error_m") is not None and t["outcome"] in ("success", "early_stop")]
    out = [figure(f"{prefix} success", sum(t["outcome"] == "success" for t in trials), "trials", n=len(trials)),
           figure(f"{prefix} over-tracing", sum(t["outcome"] == "over_tracing" for t in trials), "trials",
                  n=len(trials)),
           figure(f"{prefix} early stop", sum(t["outcome"] == "early_stop" for t in trials), "trials",
                  n=len(trials))]
    if held:
        err_mm = np.array([t["end_error_m"] for t in held]) * 1e3
        out.append(summarise(f"{prefix} |stop - end|", np.abs(err_mm), "mm"))
        out.append(figure(f"{prefix} stop - end (mean)", float(err_mm.mean()), "mm", n=len(held)))
    return out


def run(options: BenchOptions) -> BenchReport:
    trials = options.n(5, 2)
    objects = ("shoelace", "cable", "towel", "cloth")
    report = BenchReport("stop", config={"objects": ",".join(objects), "trials_per_object": trials,
                                         "camera_delays_s": f"0,{DELAY_S:g}", "model": options.model or "bundled",
                                         "clock": "simulated", "inference_latency_s": 0.03})
    for delay in (0.0, DELAY_S):
        for name, (controller, sim) in VARIANTS.items():
            if delay == 0.0 and sim["camera_stamp"] == "capture":
                continue  # without a delay, capture and arrival stamps are the same run
            cfg = EvalConfig(objects=objects, trials=trials, seed=0, model=options.model, workers=2,
                             controller=controller,
                             sim={**sim, "top_camera_delay_s": delay, "tactile_camera_delay_s": delay})
            result = run_evaluation(cfg, progress=False)
            rows = _figures(f"delay {delay * 1e3:.0f} ms, {name}:", result.trials)
            (report.baselines if name == "before" else report.results).extend(rows)
    return report
