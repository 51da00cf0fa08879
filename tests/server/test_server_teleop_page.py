"""The teleoperation page (``GET /teleop``): its CSP, no HTML sinks, and a recording driven from headless Chromium."""
from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import time
from pathlib import Path

import httpx
import pytest

from cdp_browser import Browser, find_chromium
from server_harness import TOKEN, running_server, sim_config
from test_server_dashboard import SCRIPT_SINKS

REPO = Path(__file__).resolve().parents[2]
PAGE = REPO / "server" / "static" / "teleop.html"
HOSTILE_OPERATOR = "<img src=x onerror=window.__xss=1><b id=injected>ada</b>"
HOSTILE_OBJECT = "<img src=x onerror=window.__xss=2>"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    episodes = tmp_path_factory.mktemp("episodes")
    # the page under test, not the frame rate of a shared CI box: the gate's rate limits relaxed
    config = sim_config(episodes, teleop={"recording": {"max_duration_s": 3.0, "min_duration_s": 1.0,
                                                        "min_rate_fraction": 0.3, "max_dropped_fraction": 0.7}})
    with running_server(config) as (base, controller):
        yield base, controller, episodes
        # a failed test may leave an episode open: end it so the server shuts down promptly
        service = None
        with httpx.Client(base_url=base, timeout=60, headers={"Authorization": f"Bearer {TOKEN}"}) as client:
            service = client.get("/v1/recording/status").json()
            if service["state"] == "recording":
                client.post("/v1/recording/stop")
            if service["state"] in ("recording", "review"):
                client.post("/v1/recording/discard")


def _chromium() -> str:
    exe = find_chromium()
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("CI must run the teleoperation page test: install Debian's chromium (make system-deps)")
        pytest.skip("chromium not installed (apt-get install chromium, or `make system-deps`)")
    return exe


def test_teleop_page_is_served_with_the_hash_of_its_own_script(server):
    """``/teleop`` is the page file, with a CSP whose only inline script is that file's script (by hash)."""
    base, _, _ = server
    r = httpx.get(base + "/teleop", timeout=10)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert r.text == PAGE.read_text(encoding="utf-8")
    html = r.text
    bodies = re.findall(r"<script>(.*?)</script>", html, re.DOTALL)
    assert len(bodies) == 1
    want = "'sha256-" + base64.b64encode(hashlib.sha256(bodies[0].encode()).digest()).decode() + "'"
    csp = r.headers["content-security-policy"]
    script_src = next(d for d in csp.split("; ") if d.startswith("script-src "))
    assert script_src.split()[1:] == ["'self'", want]
    assert "default-src 'none'" in csp and "connect-src 'self'" in csp and "img-src 'self'" in csp
    assert r.headers["x-frame-options"] == "DENY"
    # the dashboard keeps its own policy (its own script's hash, not the teleoperation page's)
    dash = httpx.get(base + "/", timeout=10)
    assert want not in dash.headers["content-security-policy"]


def test_teleop_page_script_has_no_html_sinks_and_no_external_assets():
    """Static check: the page never parses strings as HTML and loads nothing from elsewhere."""
    page = PAGE.read_text(encoding="utf-8")
    script = page[page.index("<script>"):page.index("</script>")]
    assert [sink for sink in SCRIPT_SINKS if sink in script] == []
    assert re.findall(r"(?:src|href)=\"(?:https?:)?//", page) == []
    assert "http://" not in script and "https://" not in script


def test_status_gives_the_maxima_for_the_gauges(server):
    """``/v1/status`` adds ``w_max`` per arm and ``lambda_w``, so the page can draw w / w_max and the line."""
    base, controller, _ = server
    doc = httpx.get(base + "/v1/status", timeout=10).json()
    want = {a: pytest.approx(controller.manipulability.w_max[a]) for a in ("left", "right")}
    assert doc["manipulability_w_max"] == want
    assert all(w > 0 for w in doc["manipulability_w_max"].values())
    assert doc["manipulability_lambda_w"] == pytest.approx(0.2)


def _no_constant(name: str):
    raise AssertionError(f"/v1/status is not strict JSON: it has {name}")


def _type(browser: Browser, element_id: str, text: str) -> None:
    """Focus an input and type into it (real key input through CDP), then leave it (fires change)."""
    browser.eval(f"(e => {{ e.focus(); e.select && e.select(); }})(document.getElementById('{element_id}')); true")
    browser.send("Input.insertText", text=text)
    browser.eval(f"document.getElementById('{element_id}').blur(); true")


def _text(browser: Browser, element_id: str) -> str:
    return browser.eval(f"document.getElementById('{element_id}').textContent")


def test_teleop_page_records_and_discards_an_episode(server, tmp_path):
    """Type the token, press Start: recording; the simulated operator ends the episode; the gate's verdict
    shows; Discard leaves nothing behind. Hostile object and operator names stay text."""
    base, _, episodes = server
    exe = _chromium()
    started = time.monotonic()
    browser = Browser(exe)
    try:
        browser.navigate(base + "/teleop")
        browser.wait_for("['none','idle','done'].includes(document.getElementById('rec-state').textContent)", 20)
        # no token: the start is refused, and the page says so as text
        browser.eval("document.getElementById('start').click(); true")
        browser.wait_for("document.getElementById('msg').textContent.includes('401')", 10)
        assert "token" in _text(browser, "msg")
        _type(browser, "token", TOKEN)
        assert browser.eval("sessionStorage.getItem('vitac_token')") == TOKEN
        # a hostile object name: refused by the API (422), its echo shown as text
        _type(browser, "object", HOSTILE_OBJECT)
        browser.eval("document.getElementById('start').click(); true")
        browser.wait_for("document.getElementById('msg').textContent.includes('422')", 10)
        assert HOSTILE_OBJECT in _text(browser, "msg")
        browser.eval("document.getElementById('object').value = ''; true")
        _type(browser, "object", "cable")
        _type(browser, "operator", HOSTILE_OPERATOR)
        _type(browser, "episodes", "2")
        browser.eval("document.getElementById('start').click(); true")
        browser.wait_for("document.getElementById('rec-state').textContent === 'recording'", 30)
        assert _text(browser, "msg") == ""
        session = browser.eval("[...document.querySelectorAll('#session dd')].map(d => d.textContent)")
        assert session[:2] == ["cable", HOSTILE_OPERATOR]
        # the views play, the gauges show w / w_max with the line at 0.2, the leader's alert state is shown
        browser.wait_for("document.getElementById('top').naturalWidth > 0 && "
                         "document.getElementById('tactile').naturalWidth > 0", 20)
        browser.wait_for("document.querySelector('#gauge-right .alert').dataset.pattern !== ''", 10)
        browser.wait_for("ARMS.every(a => document.getElementById('gauge-' + a).textContent.includes('w_max'))", 10)
        assert browser.eval("parseFloat(document.querySelector('#gauge-left .line').style.left)") == 20
        # /v1/status stays strict JSON while a leader drives (its completion is NaN: JSON.parse refuses NaN)
        json.loads(httpx.get(base + "/v1/status", timeout=10).text, parse_constant=_no_constant)
        assert browser.eval("parseFloat(document.querySelector('#gauge-right .fill').style.width)") > 20
        browser.screenshot(tmp_path / "teleop.png")
        # the simulated operator ends the episode within max_duration_s: the gate's verdict appears
        browser.wait_for("document.getElementById('rec-state').textContent === 'review'", 30)
        browser.wait_for("['passed','failed'].includes(document.getElementById('gate-verdict').textContent)", 5)
        assert browser.eval("document.querySelectorAll('#gate-figures dt').length") > 0
        verdict = httpx.get(base + "/v1/recording/status", timeout=10).json()["gate"]
        assert _text(browser, "gate-verdict") == ("passed" if verdict["ok"] else "failed")
        assert browser.eval("[...document.querySelectorAll('#gate-reasons li')].map(l => l.textContent)") == \
            verdict["reasons"]
        pending = httpx.get(base + "/v1/recording/status", timeout=10).json()["pending"]
        assert (episodes / pending).exists()
        browser.eval("document.getElementById('discard').click(); true")
        browser.wait_for("document.getElementById('rec-state').textContent === 'idle'", 20)
        browser.wait_for("[...document.querySelectorAll('#counts tr')].some(tr => tr.children[0].textContent === "
                         "'cable' && tr.children[1].textContent === '0 / 2' && tr.children[2].textContent === '1')", 5)
        assert not (episodes / pending).exists()
        # nothing from the names became an element, no script ran
        assert browser.eval("document.querySelectorAll('#session img, #session b, #msg img, #injected').length") == 0
        assert browser.eval("window.__xss === undefined")
    finally:
        browser.close()
    assert time.monotonic() - started < 60


def test_idle_views_carry_no_frame_time(server):
    """Frames of the idle views (no stamped run) go out without ``X-Frame-Time``: no made-up capture time."""
    from vitac.server.bench_display import read_latencies

    base, _, _ = server
    port = int(base.rsplit(":", 1)[1])
    stamped, _, unstamped = read_latencies(port, "/v1/stream/top.mjpg", TOKEN, 1.0)
    assert stamped == [] and unstamped > 0
    with pytest.raises(RuntimeError, match="401"):
        read_latencies(port, "/v1/stream/top.mjpg", None, 1.0)


def test_display_latency_measures_every_frame_of_a_stamped_run():
    """``display_latency``: each part of a stamped trace carries its capture time; the figure is positive
    and below a second (loopback), with as many parts as the stream rate gives."""
    from vitac.server.bench_display import display_latency

    out = display_latency(seconds=1.5, views=("top",), stream_fps=20.0, image_size=64)
    top = out["client"]["top"]
    assert top["unstamped"] == 0 and top["frames"] >= 10, top
    assert 0.0 < top["min_ms"] <= top["median_ms"] <= top["p99_ms"] < 1000.0, top
    assert 0 < top["new_frames"]["frames"] <= top["frames"]
