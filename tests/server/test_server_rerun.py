"""`vitac serve --sim --rerun-save F.rrd`: the daemon's live Rerun logger records the sim trace."""
from __future__ import annotations

import json
import re
import signal

import httpx
import numpy as np
import pytest

from server_harness import auth, free_port, spawn_daemon, wait_healthy, wait_state
from vitac.runtime.episode import Episode, list_episodes
from vitac.runtime.viewer import entities as E
from vitac.runtime.viewer.rrd_contents import read_rrd

pytest.importorskip("rerun")


def _logged_line(out: str) -> str:
    for line in out.splitlines():
        try:
            msg = json.loads(line).get("msg", "")
        except ValueError:
            continue
        if msg.startswith("rerun:"):
            return msg
    raise AssertionError(f"no 'rerun:' log line in\n{out[-3000:]}")


def test_serve_rerun_save_records_the_sim_trace(tmp_path):
    """A trace through the daemon with --rerun-save: after SIGTERM the .rrd holds one row per logged
    step of the run's episode (cameras, contact, TCP), its predicted completion, and its events."""
    port, rrd, episodes = free_port(), tmp_path / "live.rrd", tmp_path / "episodes"
    proc = spawn_daemon(port, episodes, "--rerun-save", str(rrd))
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as client:
            wait_healthy(client, proc)
            assert not rrd.exists()  # written when the daemon stops, never half-written under its name
            r = client.post("/v1/tracing/start", json={"max_duration_s": 1.5}, headers=auth())
            assert r.status_code == 202, r.text
            wait_state(client, {"completed", "stopped", "idle"}, timeout=60)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out[-3000:]
    line = _logged_line(out)  # "rerun: N steps logged (D dropped, I without images) to FILE"
    m = re.match(r"rerun: (\d+) steps logged \((\d+) dropped, (\d+) without images\) to (.+)$", line)
    assert m, line
    logged, dropped, no_images = (int(m.group(k)) for k in (1, 2, 3))
    assert m.group(4) == str(rrd)
    files = list_episodes(episodes)
    assert len(files) == 1 and rrd.is_file()
    rec = read_rrd(rrd)
    with Episode.open(files[0]) as ep:
        assert len(ep) >= 20 and logged + dropped == len(ep), line
        for path in (E.CONTACT, E.tcp_path("right")):
            assert len(rec[path]) == logged, path
        for path in (E.TOP, E.TACTILE):  # a shared box may thin out images: the logger says how many
            assert len(rec[path]) == logged - no_images > 0, path
        if dropped == 0:  # a shared box may drop steps: the logger says so, the run never waits
            pred = ep.predictions["completion"]
            got = np.array([v[0] for v in rec[E.COMPLETION_PREDICTED].column("Scalars:scalars")])
            np.testing.assert_allclose(got, pred[np.isfinite(pred)], atol=1e-12)
        kinds = {e["kind"] for e in ep.events}
    texts = " ".join(t[0] for t in rec[E.EVENTS].column("TextLog:text"))
    assert all(f"[{k}]" in texts for k in kinds), (kinds, texts[:500])
