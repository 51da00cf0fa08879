"""The dashboard in headless Chromium: load, press Start, watch state and completion, press Stop."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from cdp_browser import Browser, find_chromium
from server_harness import TOKEN, running_server, sim_config

REPO = Path(__file__).resolve().parents[2]


def test_dashboard_start_watch_stop(tmp_path):
    """Start from the page turns the state to running and grows the completion; Stop ends it."""
    exe = find_chromium()
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("CI must run the dashboard test: install Debian's chromium (make system-deps)")
        pytest.skip("chromium not installed (apt-get install chromium, or `make system-deps`)")
    config = sim_config(tmp_path / "episodes", sim={"object": "towel", "image_size": 160})
    with running_server(config) as (base, _controller):
        browser = Browser(exe)
        try:
            browser.navigate(base + "/")
            browser.eval(f"localStorage.setItem('vitac_token', '{TOKEN}'); location.reload(); true")
            browser.wait_for("document.readyState === 'complete' && document.getElementById('token').value.length > 0")
            browser.wait_for("['idle','completed','stopped'].includes(document.getElementById('state').textContent)")
            browser.eval("document.getElementById('start').click(); true")
            browser.wait_for("document.getElementById('state').textContent === 'running'")
            completion = "parseFloat([...document.querySelectorAll('#status dt')].find(d => d.textContent === 'completion')" \
                         ".nextElementSibling.textContent) || 0"
            browser.wait_for(f"({completion}) > 0.5")
            browser.wait_for("document.getElementById('top').naturalWidth > 0 && "
                             "document.getElementById('tactile').naturalWidth > 0")
            shot = browser.screenshot(tmp_path / "dashboard.png")
            assert shot.stat().st_size > 10_000
            if os.environ.get("VITAC_SAVE_SCREENSHOT"):
                shutil.copyfile(shot, REPO / "docs" / "dashboard.png")
            browser.eval("document.getElementById('stop').click(); true")
            browser.wait_for("['stopped','completed'].includes(document.getElementById('state').textContent)")
            browser.wait_for("document.querySelectorAll('#episodes tr').length >= 1")
        finally:
            browser.close()


SCRIPT_SINKS = ("innerHTML", "outerHTML", "insertAdjacentHTML", "document.write", "createContextualFragment")


def test_dashboard_script_has_no_html_sinks():
    """Static check: the scripts of every served page (the dashboard, the teleoperation page) never
    parse strings as HTML (values go in as text/DOM nodes)."""
    from vitac.server.main import PAGES

    assert {"/", "/teleop"} <= set(PAGES)
    for path, file in PAGES.items():
        page = file.read_text()
        script = page[page.index("<script>"):page.index("</script>")]
        assert [sink for sink in SCRIPT_SINKS if sink in script] == [], path


HOSTILE_NAMES = ("<img src=x onerror=alert(1)>.hdf5", "<img src=x onerror=window.__xss=1>.hdf5",
                 "<b id=injected>bold.hdf5")


def test_dashboard_shows_hostile_file_names_as_text(tmp_path):
    """Episode files named like HTML are shown as text (no element from them, no script run), flagged
    unreadable, with their error as text too."""
    exe = find_chromium()
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("CI must run the dashboard test: install Debian's chromium (make system-deps)")
        pytest.skip("chromium not installed (apt-get install chromium, or `make system-deps`)")
    episodes = tmp_path / "episodes"
    episodes.mkdir()
    for name in HOSTILE_NAMES:
        (episodes / name).write_bytes(b"<script>window.__xss=2</script> not an HDF5 file")
    config = sim_config(episodes, sim={"object": "cable", "image_size": 64})
    with running_server(config) as (base, _controller):
        browser = Browser(exe)
        try:
            browser.navigate(base + "/")
            browser.wait_for("document.querySelectorAll('#episodes tr').length === 3")
            assert browser.eval("document.querySelectorAll('#episodes img, #episodes b, #injected').length") == 0
            cells = browser.eval("[...document.querySelectorAll('#episodes tr td:first-child')]"
                                 ".map(td => td.textContent + '|' + td.title)")
            assert sorted(cells) == sorted(f"{n[:-5]}|{episodes / n}" for n in HOSTILE_NAMES)
            assert browser.eval("[...document.querySelectorAll('#episodes tr td:nth-child(2)')]"
                                ".every(td => td.textContent === 'unreadable' && td.title.length > 0)")
            assert browser.eval("window.__xss === undefined")
        finally:
            browser.close()
