"""The real-time tracing controller (torch-free): chunks -> joints -> Ruckig -> robot, with safety.

See docs/controller.md for the loop, its settings and their defaults. Public API (the
server's contract, docs/contracts.md "Controller"):
:class:`TracingController`, :func:`build_sim_controller`, :func:`build_controller_from_config`,
:class:`TraceParams`, :class:`ControllerConfig`, :class:`ControllerState`, :class:`ControllerStatus`,
:class:`ControllerEvent`, :class:`EventSubscription`, :class:`StartRefused`, :class:`Fault`, :class:`FaultKind`.
"""
from vitac.runtime.control.config import ControllerConfig, TraceParams
from vitac.runtime.control.events import EventBus, EventSubscription
from vitac.runtime.control.factory import build_controller_from_config, build_expert_policy, build_sim_controller
from vitac.runtime.control.plant import HardwarePlant, Plant, SimPlant
from vitac.runtime.control.states import (ControllerEvent, ControllerFault, ControllerState, ControllerStatus, Fault,
                                          FaultKind, StartRefused)
from vitac.runtime.control.tracing_controller import TracingController
from vitac.runtime.control.step_record import RunSummary

__all__ = ["ControllerConfig", "TraceParams", "EventBus", "EventSubscription", "build_controller_from_config",
           "build_expert_policy", "build_sim_controller", "HardwarePlant", "Plant", "SimPlant", "ControllerEvent",
           "ControllerFault", "ControllerState", "ControllerStatus", "Fault", "FaultKind", "StartRefused",
           "TracingController", "RunSummary"]
