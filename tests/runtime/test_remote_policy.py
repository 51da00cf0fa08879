"""Remote inference: a real policy server on loopback serving the bundled sim policy.

Properties: outputs through the server equal the local OnnxPolicy's exactly (raw, PNG) and
closely (JPEG); the robot side exposes the model's attributes from the server's metadata; a
missing/wrong token and another protocol version are refused at the handshake while the
server keeps serving; a bad request gets an error reply, a slow one a timeout; a server killed
mid-trace ends the trace in a controlled stop naming the server; a closed-loop trial through
the server has the local trial's outcome.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vitac.runtime.control import ControllerState, FaultKind, build_sim_controller
from vitac.runtime.control.factory import load_policy
from vitac.runtime.episode import Episode
from vitac.runtime.errors import ConfigError, InputError
from vitac.runtime.evaluation.config import default_model_path
from vitac.runtime.policy import OnnxPolicy, OnnxPolicyConfig
from vitac.runtime.policy_base import Policy
from vitac.runtime.remote import (PolicyServer, ProtocolMismatchError, RemotePolicy, RemotePolicyError,
                                  RemoteRefusedError)
from vitac.runtime.remote import protocol as proto
from vitac.runtime.remote import remote_policy as remote_policy_module
from vitac.runtime.remote.msgpack_numpy import packb, unpackb

MODEL = default_model_path()
TOKEN = "test-token-0123456789abcdef"
pytestmark = pytest.mark.skipif(not MODEL.is_file(), reason="bundled sim policy not built (make sim-model)")


@pytest.fixture(scope="module")
def local() -> OnnxPolicy:
    return OnnxPolicy.load(MODEL, OnnxPolicyConfig(providers=["cpu"], intra_op_threads=1))


@pytest.fixture(scope="module")
def server(local):
    srv = PolicyServer(local, port=0, token=TOKEN).start()
    yield srv
    srv.close()


def _connect(server, **kw) -> RemotePolicy:
    return RemotePolicy.connect({"url": server.url, "token": TOKEN, **kw})


def _observations(local: OnnxPolicy, n: int = 3, smooth: bool = False):
    """``n`` (state, top, tactile) triples: noise images, or smooth ones (blobs on a gradient)."""
    rng = np.random.default_rng(7)
    mean = np.asarray(local.model_metadata.normalisation.state_mean, np.float32)
    h, w, _ = local.image_shapes["top"]
    yy, xx = np.mgrid[0:h, 0:w]
    out = []
    for _ in range(n):
        state = (mean + 0.01 * rng.standard_normal(16)).astype(np.float32)
        if smooth:
            cy, cx = rng.uniform(20, 70, 2)
            blob = 120 * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / 200.0)
            base = np.stack([xx * 1.5, yy * 1.2, 80 + 0 * xx], -1) + blob[..., None]
            top, tactile = np.clip(base, 0, 255).astype(np.uint8), np.clip(base[::-1] + 20, 0, 255).astype(np.uint8)
        else:
            top = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
            tactile = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        out.append((state, top, tactile))
    return out


@pytest.mark.parametrize("codec", ["raw", "png"])
def test_lossless_codecs_give_exactly_the_local_outputs(local, server, codec):
    """raw and PNG images: actions and completion through the server equal local inference bit for bit."""
    with _connect(server, image_codec=codec) as remote:
        for state, top, tactile in _observations(local):
            want, got = local.predict(state, top, tactile), remote.predict(state, top, tactile)
            assert got.actions.dtype == np.float32 and got.actions.shape == (local.chunk_size, 16)
            np.testing.assert_array_equal(got.actions, want.actions)
            np.testing.assert_array_equal(got.completion, want.completion)


def test_jpeg_outputs_are_close_to_the_local_ones(local, server):
    """JPEG at quality 95 on smooth images: actions within 5 mm / 0.05 of local, completion within 0.05."""
    with _connect(server, image_codec="jpeg", jpeg_quality=95) as remote:
        for state, top, tactile in _observations(local, smooth=True):
            want, got = local.predict(state, top, tactile), remote.predict(state, top, tactile)
            np.testing.assert_allclose(got.actions, want.actions, atol=5e-3)
            np.testing.assert_allclose(got.completion, want.completion, atol=0.05)


def test_the_robot_side_exposes_the_models_attributes_from_the_servers_metadata(local, server):
    """metadata, preprocessing, image shapes, names, chunk size, fps and state space equal OnnxPolicy's."""
    with _connect(server) as remote:
        assert remote.metadata == local.metadata
        assert remote.preprocessing == local.preprocessing
        assert remote.image_shapes == local.image_shapes
        assert remote.state_names == local.state_names and remote.action_names == local.action_names
        assert (remote.chunk_size, remote.fps, remote.state_space) == (local.chunk_size, local.fps, local.state_space)
        assert remote.server["model"] == MODEL.name and remote.providers == local.providers


@pytest.mark.parametrize("token,reason", [(None, "missing token"), ("not-the-token-0123456789", "wrong token")])
def test_a_missing_or_wrong_token_is_refused_at_the_handshake(local, server, token, reason, monkeypatch):
    """401 with the reason; counted; the server keeps serving a client with the right token."""
    monkeypatch.delenv("VITAC_POLICY_TOKEN", raising=False)
    monkeypatch.delenv("VITAC_POLICY_TOKEN_FILE", raising=False)
    before = server.refused
    with pytest.raises(RemoteRefusedError) as info:
        RemotePolicy.connect({"url": server.url, "token": token})
    assert info.value.status == 401 and reason in str(info.value) and server.url in str(info.value)
    assert server.refused == before + 1
    state, top, tactile = _observations(local, 1)[0]
    with _connect(server) as remote:
        np.testing.assert_array_equal(remote.predict(state, top, tactile).actions, local.predict(state, top, tactile).actions)


def test_the_token_is_read_from_a_file_named_in_the_environment(local, server, tmp_path, monkeypatch):
    """VITAC_POLICY_TOKEN_FILE supplies the token when the config gives none."""
    f = tmp_path / "token"
    f.write_text(TOKEN + "\n")
    monkeypatch.setenv("VITAC_POLICY_TOKEN_FILE", str(f))
    RemotePolicy.connect({"url": server.url}).close()


def test_another_protocol_version_is_refused_at_the_handshake(server, monkeypatch):
    """A client speaking version 2 gets ProtocolMismatchError naming both versions (HTTP 426)."""
    monkeypatch.setattr(remote_policy_module, "PROTOCOL_VERSION", 2)
    with pytest.raises(ProtocolMismatchError) as info:
        _connect(server)
    assert info.value.local == 2 and info.value.remote == str(proto.PROTOCOL_VERSION)
    assert "vitac-remote/2" in str(info.value)


def test_a_hello_with_another_protocol_version_is_refused_by_the_client(local):
    """The client checks the version in the server's hello too (a server that skips the header check)."""
    srv = PolicyServer(local, port=0, token=TOKEN)
    srv._hello = packb({**unpackb(srv._hello), "protocol": 99})
    with srv:
        with pytest.raises(ProtocolMismatchError) as info:
            _connect(srv)
    assert info.value.remote == 99


def test_a_bad_request_gets_an_error_reply_and_the_connection_survives(local, server):
    """A wrong state shape -> {"type": "error", "error": "InputError"}; the next good request is answered."""
    from websockets.sync.client import connect

    headers = {proto.AUTH_HEADER: f"Bearer {TOKEN}", proto.PROTOCOL_HEADER: str(proto.PROTOCOL_VERSION)}
    state, top, tactile = _observations(local, 1)[0]
    with connect(server.url, additional_headers=headers, proxy=None) as ws:
        assert unpackb(ws.recv(timeout=5))["type"] == "hello"
        ws.send(packb({"type": "infer", "id": 1, "state": state[:5], "top": top, "tactile": tactile}))
        reply = unpackb(ws.recv(timeout=5))
        assert reply["type"] == "error" and reply["id"] == 1 and reply["error"] == "InputError"
        assert "state" in reply["message"] and "Traceback" not in reply["message"]
        ws.send(b"\x00not msgpack")
        assert unpackb(ws.recv(timeout=5))["type"] == "error"
        ws.send(packb({"type": "infer", "id": 2, "state": state, "top": top, "tactile": tactile}))
        reply = unpackb(ws.recv(timeout=5))
        assert reply["type"] == "result" and reply["id"] == 2
        np.testing.assert_array_equal(reply["actions"], local.predict(state, top, tactile).actions)


def test_inputs_are_checked_before_sending(local, server):
    """A wrongly sized image raises InputError on the robot, naming the camera and the expected shape."""
    state, top, tactile = _observations(local, 1)[0]
    with _connect(server) as remote, pytest.raises(InputError, match="top"):
        remote.predict(state, top[:50], tactile)


class _SlowPolicy(Policy):
    """Delegates to a policy after sleeping ``delay_s`` [s] on the first call (a stalled GPU)."""

    def __init__(self, inner: OnnxPolicy, delay_s: float):
        self.inner, self.delay_s, self.calls = inner, delay_s, 0
        self.metadata, self.providers, self.path = inner.metadata, inner.providers, inner.path

    def predict(self, state, top, tactile):
        self.calls += 1
        if self.calls == 1:
            time.sleep(self.delay_s)
        return self.inner.predict(state, top, tactile)


def test_a_slow_answer_times_out_and_its_late_reply_is_skipped(local):
    """request_timeout_s passes -> RemotePolicyError; the next request gets its own chunk, not the stale one."""
    obs = _observations(local, 2)
    with PolicyServer(_SlowPolicy(local, 0.6), port=0, token=TOKEN) as srv, \
            _connect(srv, request_timeout_s=0.2) as remote:
        with pytest.raises(RemotePolicyError, match="no answer within 0.2 s"):
            remote.predict(*obs[0])
        remote.config.request_timeout_s = 5.0
        np.testing.assert_array_equal(remote.predict(*obs[1]).actions, local.predict(*obs[1]).actions)


def test_an_unreachable_server_is_a_clear_error(server):
    """Nothing listening -> RemotePolicyError 'cannot connect' naming the address."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(RemotePolicyError, match=f"ws://127.0.0.1:{port}: cannot connect"):
        RemotePolicy.connect({"url": f"ws://127.0.0.1:{port}", "connect_timeout_s": 2.0})


def test_load_policy_takes_a_server_address_with_settings_in_the_query(server):
    """``ws://host:port?image_codec=jpeg`` (also as a Path, which collapses '//') -> a RemotePolicy."""
    remote = load_policy(f"{server.url}?image_codec=jpeg&jpeg_quality=80", remote={"token": TOKEN})
    assert isinstance(remote, RemotePolicy) and remote.config.image_codec == "jpeg"
    assert remote.config.jpeg_quality == 80 and remote.url == server.url
    remote.close()
    mangled = load_policy(Path(server.url), remote={"token": TOKEN})
    assert mangled.url == server.url
    mangled.close()
    with pytest.raises(ConfigError, match="token"):
        load_policy(f"{server.url}?token=abc")
    with pytest.raises(ConfigError, match="port"):
        load_policy("ws://127.0.0.1")


def test_no_token_beyond_loopback_is_refused(local):
    """Binding 0.0.0.0 without a token needs allow_open."""
    with pytest.raises(ConfigError, match="token"):
        PolicyServer(local, host="0.0.0.0", port=0)


def test_arrays_of_refused_dtypes_or_wrong_byte_counts_are_refused_on_the_wire():
    """Object arrays are never sent; a received array whose bytes disagree with its shape is refused."""
    from vitac.runtime.remote.msgpack_numpy import WireFormatError

    a = np.arange(6, dtype=np.float32).reshape(2, 3)
    back = unpackb(packb({"a": a, "n": np.int64(3)}))
    np.testing.assert_array_equal(back["a"], a)
    assert back["a"].dtype == np.float32 and back["n"] == 3
    with pytest.raises(WireFormatError, match="dtype"):
        packb({"a": np.array([object()], dtype=object)})
    import msgpack

    forged = msgpack.packb({"a": {"__ndarray__": True, "dtype": "<f4", "shape": [1000, 1000], "data": b"1234"}})
    with pytest.raises(WireFormatError, match="needs 4000000 bytes"):
        unpackb(forged)
    with pytest.raises(WireFormatError, match="map"):
        unpackb(msgpack.packb([1, 2]))


class _Relabelled(Policy):
    """Another model behind the same graph: the local policy with a changed metadata document."""

    def __init__(self, inner: OnnxPolicy, **changes):
        self.inner = inner
        self.metadata, self.providers, self.path = {**inner.metadata, **changes}, inner.providers, inner.path

    def predict(self, state, top, tactile):
        return self.inner.predict(state, top, tactile)


def test_after_a_restart_the_next_call_reconnects_and_refuses_another_model(local):
    """Server stopped -> 'cannot connect'; a server restarted on the same port is used by the next
    call; one serving another model (different metadata) is refused."""
    obs = _observations(local, 1)[0]
    first = PolicyServer(local, port=0, token=TOKEN).start()
    port = first.port
    remote = _connect(first, connect_timeout_s=2.0)
    first.close()
    with pytest.raises(RemotePolicyError, match="cannot connect"):
        remote.predict(*obs)
    with PolicyServer(local, port=port, token=TOKEN):
        np.testing.assert_array_equal(remote.predict(*obs).actions, local.predict(*obs).actions)
    with PolicyServer(_Relabelled(local, fps=15.0), port=port, token=TOKEN):
        with pytest.raises(RemotePolicyError, match="another model"):
            remote.predict(*obs)
    remote.close()


# ------------------------------------------------------------------ the server going away mid-trace
def _start_server_process(tmp_path: Path) -> tuple[subprocess.Popen, str]:
    """``vitac policy-server`` in its own process on a free port; returns it and its address."""
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN)
    token_file.chmod(0o600)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "vitac", "policy-server", "--model", str(MODEL), "--port", "0",
                             "--token-file", str(token_file), "--providers", "cpu", "--threads", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()  # blocks until the port is bound (or the process died)
    if "listening on" not in line:
        proc.kill()
        raise AssertionError(f"policy server did not start: {line!r} {proc.stderr.read()[-2000:]}")
    return proc, line.split("listening on", 1)[1].strip()


class _KillingRemotePolicy(RemotePolicy):
    """A RemotePolicy that SIGKILLs the server process just before its ``kill_at``-th call."""

    proc: subprocess.Popen
    kill_at = 4
    calls = 0
    on_kill = staticmethod(lambda: None)

    def predict(self, state, top, tactile):
        self.calls += 1
        if self.calls == self.kill_at:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=10)
            self.on_kill()
        return super().predict(state, top, tactile)


class _RecordingRobot:
    """Delegates to the sim robot and records every joint command: (positions, velocities)."""

    def __init__(self, inner):
        self.inner, self.commands = inner, []
        self.servo_period = inner.servo_period

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def command_joints(self, positions, velocities=None):
        self.commands.append((np.array(positions, float), None if velocities is None else np.array(velocities, float)))
        return self.inner.command_joints(positions, velocities)


def test_a_server_killed_mid_trace_ends_the_trace_in_a_controlled_stop(tmp_path):
    """SIGKILL of the server process -> policy_error fault naming the server; the commands after it
    decelerate to rest (never faster than before), the arm ends at rest, the episode records why."""
    proc, url = _start_server_process(tmp_path)
    try:
        policy = _KillingRemotePolicy.connect({"url": url, "token": TOKEN, "request_timeout_s": 5.0})
        policy.proc = proc
        c = build_sim_controller("cable", model=policy, episodes_dir=tmp_path / "episodes", seed=3, realtime=False,
                                 image_size=96, config={"sim_inference_latency_s": 0.03})
        recorder: dict = {}
        begin = c.plant.begin

        def recording_begin(*a, **kw):
            out = begin(*a, **kw)
            recorder["robot"] = c.plant.robot = _RecordingRobot(c.plant.robot)
            return out

        c.plant.begin = recording_begin
        policy.on_kill = lambda: recorder.setdefault("at", len(recorder["robot"].commands))
        s = c.run_episode(timeout=120)
        assert s.state == ControllerState.FAULT and s.fault.kind == FaultKind.POLICY_ERROR, (s.stop_reason, s.fault)
        assert url in s.fault.message and "went away" in s.fault.message and "RemotePolicyError" in s.fault.message
        ep = Episode.open(s.path)
        faults = [e for e in ep.events if e["kind"] == "fault"]
        assert faults and faults[0]["fault_kind"] == "policy_error" and url in faults[0]["message"]
        assert ep.outcome["state"] == "fault" and url in ep.outcome["fault"]["message"]
        commands = recorder["robot"].commands
        at = recorder["at"]
        before = np.array([np.abs(v).max() for _, v in commands[:at] if v is not None])
        after = np.array([np.abs(v).max() for _, v in commands[at:] if v is not None])
        assert before.max() > 0.01  # it was tracing when the server died
        assert 0 < len(after) < 2 * 250  # the stop took under 2 s of servo ticks, then commands ended
        assert after.max() <= before.max() + 1e-6  # decelerating, never speeding up
        assert after[-1] < 1e-3  # the last command is at rest
        assert np.abs(c.plant.robot.read_state().joint_velocities).max() < 0.01
        assert c.plant.truth().holding
        c.close()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)


def test_a_closed_loop_trial_through_the_server_has_the_local_outcome(server, monkeypatch):
    """Same seed, same modelled latency: the trial through the server equals the local one."""
    from vitac.runtime.evaluation.config import EvalConfig
    from vitac.runtime.evaluation.run import run_trial
    from vitac.runtime.evaluation.seeds import trial_seeds

    monkeypatch.setenv("VITAC_POLICY_TOKEN", TOKEN)
    (_, _, seed), = trial_seeds(0, ["cable"], 1)
    common = {"objects": ["cable"], "trials": 1, "threads": 1}
    local = run_trial("cable", seed, EvalConfig(**common, model=MODEL))
    remote = run_trial("cable", seed, EvalConfig(**common, model=server.url))
    for key in ("outcome", "completion_ratio", "steps", "stop_reason", "success_time_s", "end_error_m"):
        assert remote[key] == local[key], key


def test_vitac_trace_runs_through_a_server_address(server, tmp_path, monkeypatch, capsys):
    """``vitac trace --sim --model ws://...`` (token from the environment) records an episode with an outcome."""
    import json

    from vitac.cli import main

    monkeypatch.setenv("VITAC_POLICY_TOKEN", TOKEN)
    served = server.served
    rc = main(["trace", "--sim", "--object", "cable", "--model", server.url, "--image-size", "96", "--latency", "0.03",
               "--episodes-dir", str(tmp_path), "--json"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["outcome"]["outcome"] in ("success", "early_stopping", "over_tracing", "object_dropping",
                                         "robot_collision")
    assert server.served > served + 1
    assert len(list(tmp_path.glob("*.hdf5"))) == 1
