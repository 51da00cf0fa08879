"""The completion stop rule and the event fan-out."""
from __future__ import annotations

import math
import threading

import pytest

from vitac.runtime.control.completion_stop import CompletionStop
from vitac.runtime.control.events import EventBus
from vitac.runtime.errors import ConfigError


def test_stop_needs_n_consecutive_steps_at_or_above_the_threshold():
    """Stop only after `steps` consecutive values >= threshold; a dip resets the count."""
    rule = CompletionStop(0.95, 3)
    seq = [0.96, 0.97, 0.9, 0.95, 0.99, 0.96, 1.0]
    out = [rule.update(v) for v in seq]
    assert out == [False, False, False, False, False, True, True]


def test_non_finite_completion_never_counts():
    """NaN resets the run of high steps."""
    rule = CompletionStop(0.9, 2)
    assert [rule.update(v) for v in (0.95, math.nan, 0.95, 0.95)] == [False, False, False, True]


def test_bad_settings_are_refused_naming_the_field():
    """Threshold outside (0, 1] or steps < 1 raise ConfigError."""
    with pytest.raises(ConfigError, match="completion_threshold"):
        CompletionStop(1.5, 3)
    with pytest.raises(ConfigError, match="completion_steps"):
        CompletionStop(0.9, 0)


def test_every_subscriber_gets_every_event_and_a_full_queue_drops_the_oldest():
    """Fan-out to two subscribers; a bounded queue keeps the newest and counts the dropped."""
    bus = EventBus(maxlen=3)
    a, b = bus.subscribe(), bus.subscribe()
    for i in range(5):
        bus.publish("info", i=i)
    assert [e.data["i"] for e in a.drain()] == [2, 3, 4] and a.dropped == 2
    assert [e.data["i"] for e in b.drain()] == [2, 3, 4]
    a.close()
    bus.publish("info", i=5)
    assert a.get(timeout=0.01) is None and b.get(timeout=0.01).data["i"] == 5


def test_get_wakes_on_publish_from_another_thread_and_on_close():
    """A blocked get returns the event published by another thread; close wakes it with None."""
    bus = EventBus()
    sub = bus.subscribe()
    threading.Timer(0.05, lambda: bus.publish("state", state="running")).start()
    e = sub.get(timeout=5.0)
    assert e is not None and e.kind == "state" and e.to_dict()["data"] == {"state": "running"}
    threading.Timer(0.05, sub.close).start()
    assert sub.get(timeout=5.0) is None and sub.closed
