"""The episode routes with bad files and bad storage: a corrupt file is flagged in a 200 list, a
start on a full or read-only episodes directory is a clear 507 that leaves no ``.partial``."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import h5py
import httpx
import numpy as np
import pytest

from server_harness import running_server, sim_config
from vitac.runtime.episode import EpisodeMeta, EpisodeWriter

HERE = Path(__file__).resolve().parent
EE = np.array([0.4, 0.1, 0.2, 1, 0, 0, 0, 0.4, 0.0, 0.2, 1, 0, 0, 0.0])


def _episode(path: Path) -> Path:
    with EpisodeWriter(path, EpisodeMeta(sim=True, object="cable", object_kind="1d"), top="raw", tactile="raw") as w:
        for i in range(6):
            img = np.full((8, 8, 3), i, np.uint8)
            w.append(top=img, tactile=img, ee_pose=EE, joint_positions=np.zeros(14), gripper=np.zeros(2),
                     qpos=np.r_[EE, 0, 0], action=np.r_[EE, 0, 0])
        w.set_outcome({"outcome": "early_stopping", "success_time_s": float("nan")})  # NaN: JSON has none
    return path


def test_episode_list_flags_corrupt_files_and_still_answers_200(tmp_path):
    """A bit-flipped and a truncated file are listed with their one-line error; the good one in full."""
    episodes = tmp_path / "episodes"
    episodes.mkdir()
    _episode(episodes / "a_good.hdf5")
    flipped = _episode(episodes / "b_flipped.hdf5")
    with h5py.File(flipped, "r") as f:
        info = f["observations/ee_pose"].id.get_chunk_info(0)
    data = bytearray(flipped.read_bytes())
    data[info.byte_offset + info.size // 2] ^= 0xFF
    flipped.write_bytes(bytes(data))
    cut = _episode(episodes / "c_cut.hdf5")
    with open(cut, "r+b") as f:
        f.truncate(cut.stat().st_size // 2)
    with running_server(sim_config(episodes)) as (base, _controller):
        with httpx.Client(base_url=base, timeout=30) as client:
            r = client.get("/v1/episodes")
            assert r.status_code == 200
            rows = {e["id"]: e for e in r.json()}
            assert rows["a_good"]["frames"] == 6 and rows["a_good"]["error"] is None
            assert rows["a_good"]["outcome"] == {"outcome": "early_stopping", "success_time_s": None}
            assert "/observations/ee_pose" in rows["b_flipped"]["error"] and rows["b_flipped"]["frames"] is None
            assert "truncated" in rows["c_cut"]["error"] or "corrupt" in rows["c_cut"]["error"]
            assert all("\n" not in (e["error"] or "") for e in rows.values())
            one = client.get("/v1/episodes/b_flipped")
            assert one.status_code == 200 and "checksum" in one.json()["error"]


START_WITHOUT_STORAGE = textwrap.dedent("""
    import json, os, resource, signal, sys
    from pathlib import Path
    sys.path.insert(0, sys.argv[3])
    from fastapi.testclient import TestClient
    from server_harness import TOKEN, sim_config
    from vitac.server.daemon import build_controller
    from vitac.server.main import build_app
    episodes, mode = Path(sys.argv[1]), sys.argv[2]
    config = sim_config(episodes)
    controller = build_controller(config)
    app = build_app(controller, config, TOKEN)
    with TestClient(app) as client:
        client.get("/v1/status")
        if mode == "full":  # no byte more may be written to a file: a full disk
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (0, resource.RLIM_INFINITY))
        elif os.geteuid() == 0:
            os.setuid(65534)  # root writes anywhere: be nobody, for whom the directory is read-only
        r = client.post("/v1/tracing/start", headers={"Authorization": f"Bearer {TOKEN}"}, json={})
        print(json.dumps({"status": r.status_code, "body": r.json(), "files": sorted(os.listdir(episodes)),
                          "state": client.get("/v1/status").json()["state"]}))
    controller.close()
""")


@pytest.mark.parametrize("mode", ["full", "read-only"])
def test_start_without_storage_is_507_and_leaves_no_partial(mode):
    """Start on a full disk or a read-only episodes directory: 507 naming the file and the cause, the
    controller still idle, and no (0-byte) ``.partial`` left. Before: 404 and an empty ``.partial``."""
    base = tempfile.mkdtemp(prefix="vitac-storage-")
    episodes = os.path.join(base, "episodes")
    try:
        os.chmod(base, 0o755)
        os.mkdir(episodes)
        if mode == "read-only":
            os.chmod(episodes, 0o555)
        proc = subprocess.run([sys.executable, "-c", START_WITHOUT_STORAGE, episodes, mode, str(HERE)],
                              capture_output=True, text=True, timeout=180)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        assert out["status"] == 507, out
        assert out["body"]["error"] == "EpisodeStorageError" and ".hdf5.partial" in out["body"]["detail"]
        cause = "file size limit" if mode == "full" else "read-only or not writable"
        assert cause in out["body"]["detail"] and "no file is left" in out["body"]["detail"]
        assert out["files"] == [] and out["state"] == "idle"
    finally:
        os.chmod(episodes, 0o755)
        shutil.rmtree(base)


def test_episodes_dir_that_is_a_file_is_a_clear_config_error(tmp_path):
    """`--check-config` fails for an episodes_dir that is a file (it said ok), and `vitac serve` with
    `--episodes-dir FILE` exits 1 with one line naming the field (it gave a traceback)."""
    afile = tmp_path / "episodes"
    afile.write_text("not a directory")
    config = tmp_path / "robot.yaml"
    config.write_text(f"backend: sim\npolicy: expert\nepisodes_dir: {afile}\n")
    r = subprocess.run([sys.executable, "-m", "vitac", "serve", "--check-config", str(config)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "episodes_dir" in r.stderr and "is a file" in r.stderr and str(config) in r.stderr
    under = tmp_path / "under.yaml"
    under.write_text(f"backend: sim\npolicy: expert\nepisodes_dir: {afile / 'sub'}\n")
    r = subprocess.run([sys.executable, "-m", "vitac", "serve", "--check-config", str(under)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "is a file, not a directory" in r.stderr
    r = subprocess.run([sys.executable, "-m", "vitac", "serve", "--sim", "--policy", "expert", "--port", "0",
                        "--episodes-dir", str(afile)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "Traceback" not in r.stderr and "episodes_dir" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
