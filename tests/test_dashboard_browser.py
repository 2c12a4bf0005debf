"""The dashboard in a real browser: Debian's headless Chromium, driven through chromedriver.

Loads the page with its token, sees live data move, presses the buttons and checks the frames
they put on the embedded drive's bus (a listener on its virtual channel); closing the page
with the drive enabled ends in QUICK_STOP on the bus. Skips where Chromium, chromedriver or
selenium is missing (``.ci/run`` installs them). ``DASHBOARD_SCREENSHOT=PATH`` keeps a
screenshot (docs/img/dashboard.png is made so).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from benchmarks.dashboard import CHROMIUM_FLAGS
from tests.dashboard_util import Running, embedded_dashboard

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")

webdriver = pytest.importorskip("selenium.webdriver")
if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
    pytest.skip("no Chromium (apt-get install chromium chromium-driver)", allow_module_level=True)

from selenium.common.exceptions import TimeoutException  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.remote.webdriver import WebDriver  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

WAIT_S = 60.0
"""Bound of every wait (a loaded machine is slow; nothing here measures speed)."""


@pytest.fixture
def browser() -> Iterator[WebDriver]:
    profile = tempfile.mkdtemp(prefix="chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for flag in (*CHROMIUM_FLAGS, f"--user-data-dir={profile}"):
        opts.add_argument(flag)
    # The driver given by path: selenium then never looks for (or downloads) one.
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=opts)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def wait(driver: WebDriver, cond: Callable[[], object], what: str) -> None:
    try:
        WebDriverWait(driver, WAIT_S, poll_frequency=0.05).until(lambda _: cond())
    except TimeoutException:
        shown = {i: text(driver, i) for i in ("ecu-state", "host-state", "link", "answers")}
        raise AssertionError(f"{what}: not within {WAIT_S:g} s; the page shows {shown}") from None


def text(driver: WebDriver, element_id: str) -> str:
    return str(driver.find_element(By.ID, element_id).text)


def press(driver: WebDriver, element_id: str) -> None:
    driver.find_element(By.ID, element_id).click()


def enter(driver: WebDriver, element_id: str, value: str) -> None:
    el = driver.find_element(By.ID, element_id)
    el.clear()
    el.send_keys(value)


def test_page_plots_live_data_and_its_buttons_reach_the_bus(browser: WebDriver) -> None:
    with embedded_dashboard() as run:
        _unauthorised(run)
        drive, bus = run.drive, run.listener
        browser.get(run.url)
        wait(browser, lambda: text(browser, "link") == "live", "WebSocket connected")
        wait(browser, lambda: int(text(browser, "updates")) >= 3, "data arriving")
        t_first = float(text(browser, "t-latest"))
        wait(browser, lambda: float(text(browser, "t-latest")) > t_first + 0.1, "time moving")
        wait(browser, lambda: text(browser, "ecu-state") == "SWITCH_ON_DISABLED", "Status shown")
        assert bus.requests() == []

        press(browser, "btn-enable")
        wait(browser, lambda: text(browser, "ecu-state") == "OPERATION_ENABLED", "enabled")
        assert bus.requests() == ["SHUTDOWN", "SWITCH_ON", "ENABLE_OPERATION"]

        enter(browser, "in-speed", "300")
        press(browser, "btn-speed")
        wait(browser, lambda: _speed_ref(run) == 300.0, "speed setpoint in TelemetrySpeed")
        wait(browser, lambda: abs(float(text(browser, "speed-value")) - 300.0) < 15.0, "speed")

        enter(browser, "in-load", "2.5")
        press(browser, "btn-load")
        wait(browser, lambda: _load(run) == 2.5, "LoadCommand on the bus")

        enter(browser, "in-speed", "99999")
        press(browser, "btn-speed")
        wait(browser, lambda: "beyond the limit" in text(browser, "answers"), "refusal shown")
        assert _speed_ref(run) == 300.0

        browser.find_element(By.CSS_SELECTOR, "#in-signal option[value='Feedback.i_a']").click()
        press(browser, "btn-add-signal")
        press(browser, "btn-pause")
        paused_at = text(browser, "btn-pause")
        press(browser, "btn-pause")
        assert paused_at == "Resume" and text(browser, "btn-pause") == "Pause"
        if shot := os.environ.get("DASHBOARD_SCREENSHOT"):
            # The whole run in view: the enable, the speed step, the load step.
            browser.find_element(By.CSS_SELECTOR, "#in-window option[value='60']").click()
            browser.execute_script("window.scrollTo(0, 0)")
            browser.save_screenshot(shot)

        press(browser, "btn-quick-stop")
        wait(browser, lambda: "QUICK_STOP" in bus.requests(), "QUICK_STOP on the bus")
        wait(browser, lambda: text(browser, "ecu-state") == "SWITCH_ON_DISABLED", "stopped")

        press(browser, "btn-fault-reset")
        wait(browser, lambda: "no fault latched" in text(browser, "answers"), "reset refused")
        assert "FAULT_RESET" not in bus.requests()

        press(browser, "btn-enable")
        wait(browser, lambda: text(browser, "ecu-state") == "OPERATION_ENABLED", "enabled again")
        # Losing the page with the drive enabled: the keep-alives stop, the loop quick-stops.
        browser.get("about:blank")
        wait(browser, lambda: bus.requests().count("QUICK_STOP") == 2, "keep-alive QUICK_STOP")
        assert drive.node.stats.keepalive_stops == 1


def _speed_ref(run: Running) -> float | None:
    from can_protocol import TelemetrySpeed

    refs = [m.speed_ref_rpm for m in run.listener.poll() if isinstance(m, TelemetrySpeed)]
    return refs[-1] if refs else None


def _load(run: Running) -> float | None:
    from can_protocol import LoadCommand

    loads = [m.torque_load for m in run.listener.poll() if isinstance(m, LoadCommand)]
    return loads[-1] if loads else None


def _unauthorised(run: Running) -> None:
    base = run.url.split("?")[0]
    token = run.dashboard.token
    wrong = ("A" if token[0] != "A" else "B") + token[1:]
    for url in (base, f"{base}?token={wrong}"):
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(url, timeout=10)
        assert err.value.code == 401
