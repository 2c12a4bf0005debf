"""The dashboard in a real browser: Debian's headless Chromium, driven through chromedriver.

Loads the page with its token, sees live data move, presses the buttons and checks the frames
they put on the embedded drive's bus (a listener on its virtual channel); closing the page
with the drive enabled ends in QUICK_STOP on the bus. Skips where Chromium, chromedriver or
selenium is missing (``.ci/run`` installs them). ``DASHBOARD_SCREENSHOT=PATH`` keeps a
screenshot (docs/img/dashboard.png is made so).
"""

from __future__ import annotations

import itertools
import math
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
        # The setpoint box shows the drive's reference (0 after Enable), not a default.
        wait(browser, lambda: _speed_ref(run) is not None, "TelemetrySpeed on the bus")
        wait(browser, lambda: value(browser, "in-speed") != "", "setpoint shown")
        assert float(value(browser, "in-speed")) == _speed_ref(run) == 0.0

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
        wait(browser, lambda: value(browser, "in-speed") == "300", "the box back at the reference")

        # Ticks at round values (1-2-5 steps), on every plot; one unit per plot.
        wait(browser, lambda: len(_ticks(browser, "plot-speed", "y")) >= 2, "speed axis drawn")
        for plot in ("plot-speed", "plot-current", "plot-fhat", "plot-load", "plot-rates"):
            for axis in ("x", "y"):
                _assert_round(_ticks(browser, plot, axis), f"{plot} {axis}")
        for key in ("Feedback.encoder_count", "Status.u_dc", "Feedback.i_a", "Feedback.i_b"):
            browser.find_element(By.CSS_SELECTOR, f"#in-signal option[value='{key}']").click()
            press(browser, "btn-add-signal")
        wait(browser, lambda: len(_custom_plots(browser)) == 3, "one plot per unit")
        assert _custom_plots(browser) == [
            "plot-custom-key-Feedback_encoder_count",
            "plot-custom-unit-V",
            "plot-custom-unit-A",
        ]
        press(browser, "btn-clear-signals")

        # Zoom: the wheel over a plot fixes its axis, a double-click lets it scale itself.
        before = _ticks(browser, "plot-speed", "y")
        browser.execute_script(
            "document.getElementById('plot-speed').dispatchEvent(new WheelEvent('wheel',"
            " {deltaY: -100, clientX: 100, clientY: 100, bubbles: true, cancelable: true}))"
        )
        wait(browser, lambda: "zoomed" in _legend(browser, "plot-speed"), "zoomed")
        wait(browser, lambda: _ticks(browser, "plot-speed", "y") != before, "zoomed ticks")
        _assert_round(_ticks(browser, "plot-speed", "y"), "zoomed speed axis")
        chain = webdriver.ActionChains(browser)
        chain.double_click(browser.find_element(By.ID, "plot-speed")).perform()
        wait(browser, lambda: "zoomed" not in _legend(browser, "plot-speed"), "automatic again")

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

        # The answer log is the server's: a reload shows it again (the drive disabled: a
        # reload on a loaded machine may outlast the keep-alive).
        log = text(browser, "answers")
        browser.refresh()
        wait(browser, lambda: text(browser, "link") == "live", "reconnected")
        wait(browser, lambda: text(browser, "answers") == log, "answer log after the reload")
        assert "ok load: load 2.5 N m" in log and "beyond the limit" in log
        wait(browser, lambda: value(browser, "in-speed") == "300", "setpoint after the reload")
        wait(browser, lambda: value(browser, "in-load") == "2.5", "load after the reload")

        press(browser, "btn-enable")
        wait(browser, lambda: text(browser, "ecu-state") == "OPERATION_ENABLED", "enabled again")
        # Losing the page with the drive enabled: the keep-alives stop, the loop quick-stops.
        browser.get("about:blank")
        wait(browser, lambda: bus.requests().count("QUICK_STOP") == 2, "keep-alive QUICK_STOP")
        assert drive.node.stats.keepalive_stops == 1


def test_tick_and_scale_functions_of_the_page(browser: WebDriver) -> None:
    """niceTicks, nextScale and fmt as pure functions, in the page's own JavaScript."""
    with embedded_dashboard() as run:
        browser.get(run.url)
        wait(browser, lambda: text(browser, "link") == "live", "WebSocket connected")
        ranges = [
            (748.5, 809.6),
            (-1209.0, 17670.0),
            (48.89, 53.89),
            (0.0, 1.0),
            (-0.003, 0.0021),
            (0.0, 2154.0),
            (1e-7, 3.3e-7),
            (299.2, 300.9),
        ]
        for lo, hi in ranges:
            for n in (3, 5, 8):
                got = browser.execute_script(f"return niceTicks({lo}, {hi}, {n})")
                step, ticks, labels = got["step"], got["ticks"], got["labels"]
                mantissa = step / 10 ** math.floor(math.log10(step) + 1e-9)
                assert round(mantissa, 9) in (1.0, 2.0, 5.0), (lo, hi, step)
                assert 2 <= len(ticks) <= n + 1, (lo, hi, n, ticks)
                assert all(lo - 1e-12 <= t <= hi + 1e-12 for t in ticks), (lo, hi, ticks)
                assert all(
                    math.isclose(b - a, step, rel_tol=1e-6) for a, b in itertools.pairwise(ticks)
                )
                _assert_round(labels, f"{lo}..{hi}")
        # The scale: grows at once, holds under noise, shrinks only after the hold.
        scale = "nextScale({lo: NaN, hi: NaN, manual: false, smallSince: null}, 295, 305, 0)"
        first = browser.execute_script(f"return {scale}")
        assert first["lo"] <= 295 and first["hi"] >= 305 and not first["manual"]
        held = browser.execute_script(
            f"let s = {scale}; for (let k = 1; k < 100; k++)"
            " s = nextScale(s, 295 + (k % 3), 305 - (k % 2), 40 * k); return s"
        )
        assert (held["lo"], held["hi"]) == (first["lo"], first["hi"])
        grown = browser.execute_script(f"return nextScale({scale}, 200, 305, 40)")
        assert grown["lo"] <= 200 and grown["hi"] >= 305
        small = f"let s = {scale}; s = nextScale(s, 300, 300.5, 100); "
        kept = browser.execute_script(small + "return nextScale(s, 300, 300.5, 2000)")
        assert (kept["lo"], kept["hi"]) == (first["lo"], first["hi"])
        shrunk = browser.execute_script(small + "return nextScale(s, 300, 300.5, 3200)")
        assert first["lo"] < shrunk["lo"] <= 300 and 300.5 <= shrunk["hi"] < first["hi"]
        formatted = browser.execute_script(
            "return [66.66666666666666, 17670.5, 0.005, 300, -0.0000123456].map((v) => fmt(v))"
        )
        assert formatted == ["66.67", "17670", "0.005", "300", "-0.00001235"]


def value(driver: WebDriver, element_id: str) -> str:
    return str(driver.find_element(By.ID, element_id).get_attribute("value"))


def _ticks(driver: WebDriver, canvas: str, axis: str) -> list[str]:
    got = driver.find_element(By.ID, canvas).get_attribute(f"data-{axis}ticks") or ""
    return got.split()


def _legend(driver: WebDriver, canvas: str) -> str:
    return str(
        driver.execute_script(
            f"return document.getElementById('{canvas}').previousElementSibling.textContent"
        )
    )


def _custom_plots(driver: WebDriver) -> list[str]:
    canvases = driver.find_elements(By.CSS_SELECTOR, "#custom-plots canvas")
    return [str(c.get_attribute("id")) for c in canvases]


def _assert_round(labels: list[str], what: str) -> None:
    """Labels of ticks a step of 1, 2 or 5 times a power of ten apart, written with that
    step's decimals (no 809.6 / 779.1, no 1.767e+4)."""
    assert len(labels) >= 2, (what, labels)
    assert not any("e" in s for s in labels), (what, labels)
    decimals = {len(s.partition(".")[2]) for s in labels}
    assert len(decimals) == 1, (what, labels)
    (d,) = decimals
    values = [round(float(s) * 10**d) for s in labels]
    steps = {b - a for a, b in itertools.pairwise(values)}
    assert len(steps) == 1, (what, labels)
    (step,) = steps
    mantissa = step / 10 ** math.floor(math.log10(step))
    assert mantissa in (1, 2, 5) or (d > 0 and step in (1, 2, 5)), (what, labels)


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
