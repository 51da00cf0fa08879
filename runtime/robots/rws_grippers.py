"""YuMi grippers over ABB's Robot Web Services (RWS): the RAPID ``gripper_target`` of each task.

The RAPID side (``deploy/rapid/VitacEgm_L.mod``/``_R.mod``) moves each gripper to its
``gripper_target`` [mm]; this client writes it with ``abb-robot-client``'s RWS, every
request bounded by ``rws_timeout_s`` (the library sets none). One client serves the
in-process EGM driver and, with the servo process, the parent (grippers move only outside
a trace then: ``gripper_mode`` is ``hold`` with the servo process).
"""
from __future__ import annotations

import numpy as np

from vitac.runtime.errors import ControllerError, InputError, describe_array

__all__ = ["RwsGrippers", "timeout_session", "GRIPPER_MAX_OPENING_M"]

#: the YuMi smart gripper's stroke per finger pair [m]
GRIPPER_MAX_OPENING_M = 0.025


def timeout_session(timeout_s: float):
    """A ``requests.Session`` whose every request (the Digest retry too) times out after ``timeout_s`` [s]."""
    import requests

    class _TimeoutSession(requests.Session):
        def request(self, method, url, **kwargs):
            if kwargs.get("timeout") is None:
                kwargs["timeout"] = timeout_s
            return super().request(method, url, **kwargs)

    return _TimeoutSession()


class RwsGrippers:
    """Write both grippers' targets over RWS.

    Args:
        url: the controller's RWS address (``http://192.168.125.1``).
        user, password: RWS credentials.
        timeout_s: every request's timeout [s].
    """

    def __init__(self, url: str, user: str, password: str, timeout_s: float):
        self.url, self.user, self.password, self.timeout_s = url, user, password, float(timeout_s)
        self._rws = None

    def connect(self) -> None:
        from abb_robot_client.rws import RWS

        rws = RWS(self.url, self.user, self.password)
        rws._session.close()
        rws._session = timeout_session(self.timeout_s)
        self._rws = rws

    def command(self, openings: np.ndarray) -> np.ndarray:
        """Set the openings (left, right) [m], clipped to the stroke; returns what was sent.

        Raises:
            InputError: not a finite (2,) vector (nothing is sent).
            ControllerError: RWS refused or failed the write (HTTP 401, unknown RAPID symbol,
                no connection, no answer within the timeout).
        """
        g = np.asarray(openings, dtype=float)
        if g.shape != (2,) or not np.all(np.isfinite(g)):
            raise InputError("openings", "finite (2,) [m]", describe_array(g))
        if self._rws is None:
            self.connect()
        g = np.clip(g, 0.0, GRIPPER_MAX_OPENING_M)
        for i, task in enumerate(("T_ROB_L", "T_ROB_R")):
            try:
                self._rws.set_rapid_variable_num("gripper_target", float(g[i]) * 1e3, task)  # [mm] in RAPID
            except Exception as exc:  # the library's errors are not VitacErrors: the controller would not trip
                late = f" (no answer within rws_timeout_s {self.timeout_s} s)" if "timed out" in str(
                    exc).lower() else ""
                raise ControllerError(f"RWS gripper command: setting {task}/gripper_target at "
                                      f"{self.url} failed{late}: {exc}") from exc
        return g

    def close(self) -> None:
        if self._rws is not None:
            try:
                self._rws._session.close()
            except Exception:  # noqa: BLE001 - closing a dead session
                pass
            self._rws = None
