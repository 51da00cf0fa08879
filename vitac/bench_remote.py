"""``vitac bench remote``: :mod:`vitac.runtime.benches.remote` with a 480² model for the round trip.

The runtime bench cannot build a paper-size (480²) model (no torch in ``runtime``); this
dispatcher takes it from :func:`vitac.bench_models.cached_random_model` (exported once, in a
subprocess) and hands it over. Without the [train] extra the 480² figures are reported as not
measured and the rest stands.
"""
from __future__ import annotations

import sys

from vitac.runtime.bench import BenchOptions, BenchReport
from vitac.runtime.benches import remote as runtime_remote

__all__ = ["run"]


def run(options: BenchOptions) -> BenchReport:
    from vitac.bench_models import cached_random_model

    try:
        model480 = str(cached_random_model("paper"))
    except Exception as exc:  # noqa: BLE001 - the 96² figures and the closed loop still run
        print(f"[bench remote] no 480 px model: {exc}", file=sys.stderr)
        model480 = None
    return runtime_remote.run(options, model_480=model480)
