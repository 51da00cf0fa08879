"""Remote inference: an ONNX policy served over a websocket, and the robot-side RemotePolicy.

- :mod:`.protocol` the messages and their version; :mod:`.msgpack_numpy` arrays on the wire;
  :mod:`.image_codec` raw / JPEG / PNG images; :mod:`.auth` the shared-secret token;
  :mod:`.address` ``ws://host:port`` model strings; :mod:`.errors` what can go wrong.
- :class:`~.server.PolicyServer` (``vitac policy-server``) and
  :class:`~.remote_policy.RemotePolicy` (``--model ws://host:port``). docs/remote-policy.md.
"""
from vitac.runtime.remote.address import is_remote_model, parse_remote_model
from vitac.runtime.remote.errors import ProtocolMismatchError, RemotePolicyError, RemoteRefusedError
from vitac.runtime.remote.protocol import DEFAULT_PORT, PROTOCOL_VERSION
from vitac.runtime.remote.remote_policy import RemotePolicy, RemotePolicyConfig
from vitac.runtime.remote.server import PolicyServer

__all__ = ["PolicyServer", "RemotePolicy", "RemotePolicyConfig", "RemotePolicyError", "RemoteRefusedError",
           "ProtocolMismatchError", "is_remote_model", "parse_remote_model", "PROTOCOL_VERSION", "DEFAULT_PORT"]
