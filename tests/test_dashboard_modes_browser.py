"""The dashboard's mode selector in headless Chromium (as test_dashboard_browser.py, skipped
where it skips): each mode's setpoints on the page switch the embedded drive while enabled,
through drive.api; the plant's true speed follows, and the turns the host counts."""

from __future__ import annotations

import math

from selenium.webdriver.common.by import By
from selenium.webdriver.remote.webdriver import WebDriver

from tests.dashboard_util import embedded_dashboard
from tests.test_dashboard_browser import browser, enter, press, text, wait  # noqa: F401

TWO_PI = 2.0 * math.pi


def choose(driver: WebDriver, mode: str) -> None:
    driver.find_element(By.CSS_SELECTOR, f"#in-mode option[value='{mode}']").click()


def shown(driver: WebDriver, element_id: str) -> bool:
    return bool(driver.find_element(By.ID, element_id).is_displayed())


def test_the_mode_selector_switches_the_drive_while_enabled(browser: WebDriver) -> None:  # noqa: F811
    with embedded_dashboard() as run:
        plant = run.drive.ecu.bench.plant
        browser.get(run.url)
        wait(browser, lambda: text(browser, "link") == "live", "WebSocket connected")
        press(browser, "btn-enable")
        wait(browser, lambda: text(browser, "ecu-state") == "OPERATION_ENABLED", "enabled")
        assert shown(browser, "in-vel-speed") and not shown(browser, "in-torque")

        enter(browser, "in-vel-speed", "300")
        enter(browser, "in-vel-ramp", "3000")
        press(browser, "btn-mode")
        wait(browser, lambda: abs(plant.state.w_m * 30 / math.pi - 300.0) < 15.0, "300 r/min")

        choose(browser, "torque")
        assert shown(browser, "in-torque") and not shown(browser, "in-vel-speed")
        enter(browser, "in-torque", "0")
        press(browser, "btn-mode")
        wait(browser, lambda: text(browser, "mode-active") == "torque", "torque mode in force")

        choose(browser, "velocity")
        enter(browser, "in-vel-speed", "0")
        press(browser, "btn-mode")
        wait(browser, lambda: text(browser, "mode-active") == "speed", "velocity mode in force")
        wait(browser, lambda: abs(plant.state.w_m) * 30 / math.pi < 5.0, "at rest")

        choose(browser, "position")
        enter(browser, "in-pos-turns", "2")
        enter(browser, "in-pos-v", "600")
        enter(browser, "in-pos-a", "6000")
        start = run.drive.drive.node.position
        press(browser, "btn-mode")
        wait(browser, lambda: text(browser, "mode-active") == "position", "position mode")

        def arrived() -> bool:
            moved = (run.drive.drive.node.position - start) / TWO_PI
            return abs(moved - 2.0) < 0.01 and abs(plant.state.w_m) < 0.5

        wait(browser, arrived, "two turns on")
        assert run.drive.host.report.faults == []

        enter(browser, "in-pos-v", "-5")
        press(browser, "btn-mode")
        wait(browser, lambda: "v_max_rpm must be positive" in text(browser, "answers"), "refused")
