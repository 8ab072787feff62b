"""The dashboard's page in a real headless Chromium against real daemons on the simulated rig:
the plots follow the telemetry, the page's gains and commands reach the daemon through the bus
and its answer comes back, a fault shows with its reason and reset clears it, and the page
finds a daemon that was absent, stopped and started again.

One browser and one dashboard serve the module; each test starts its own daemon on the one
endpoint the dashboard connects to (so each test also sees a daemon come and go). Every test
leaves a screenshot, `<test name>.png`, in its tmp_path (pytest keeps the last three runs under
its base temporary directory; `--basetemp DIR` names it).
"""

from __future__ import annotations

import pytest

from browser import DashboardProcess, missing_browser, open_browser, select_option, until
from daemon_process import free_port, running_daemon
from rig import HALF_RADIAN_JUMP

pytestmark = pytest.mark.skipif(bool(missing_browser()), reason=missing_browser() or "-")

PAGE_S = 15.0  # deadline for anything the page should show (it shows it within ~1 s here)


@pytest.fixture(scope="module")
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture(scope="module")
def dashboard(endpoint, tmp_path_factory):
    process = DashboardProcess(endpoint, tmp_path_factory.mktemp("dashboard") / "dashboard.log")
    yield process
    process.stop()


@pytest.fixture(scope="module")
def driver(dashboard):
    browser = open_browser()
    try:
        browser.get(dashboard.url)
        yield browser
    finally:
        browser.quit()


def keep_screenshot(request, tmp_path) -> None:
    request.getfixturevalue("driver").save_screenshot(str(tmp_path / f"{request.node.name}.png"))


def without_daemon(driver) -> None:
    """The page has seen the last test's daemon go (or none come yet), so that what it shows next
    comes from the daemon the test starts."""
    until(driver, lambda d: shows_state(d, "daemon not reachable"), PAGE_S, "the page says no daemon answers")


@pytest.fixture
def daemon(endpoint, tmp_path, request, driver):
    """A daemon for the test, on the dashboard's endpoint; the screenshot is taken before it stops."""
    without_daemon(driver)
    with running_daemon(tmp_path, "--listen", endpoint, endpoint=endpoint) as process:
        yield process
        keep_screenshot(request, tmp_path)


@pytest.fixture(autouse=True)
def screenshot(request, tmp_path):
    yield
    if "driver" in request.fixturenames and "daemon" not in request.fixturenames:
        keep_screenshot(request, tmp_path)


def text(driver, element_id: str) -> str:
    return driver.find_element("id", element_id).text


def newest_draw(driver) -> dict | None:
    return driver.execute_script("const d = window.ufmd.draws; return d.length ? d[d.length - 1] : null;")


def fill_gains(driver, **values: str) -> None:
    """As an operator types: the field keeps the focus from the selection to the last key (the
    WebDriver's clear() blurs it, and a status arriving then refilled it: 'kp = 650')."""
    from selenium.webdriver.common.keys import Keys

    for name, value in values.items():
        field = driver.find_element("id", f"gains-{name}")
        field.send_keys(Keys.CONTROL, "a")
        field.send_keys(value)


def shows_state(driver, state: str) -> bool:
    return text(driver, "state") == state


def test_the_plots_follow_the_running_daemon(driver, daemon):
    until(driver, lambda d: shows_state(d, "RUNNING"), PAGE_S, "the banner says RUNNING")
    select_option(driver, "window", "5")
    first = until(driver, newest_draw, PAGE_S, "a plot drawn")
    later = until(driver, lambda d: (n := newest_draw(d)) and n["epoch"] == first["epoch"]
                  and n["seq"] >= first["seq"] + 50 and n["t"] >= 2.5 and n, PAGE_S,
                  "the plot drawn again, 50 samples on and past the reference's first step (at 1 s)")
    assert later["t"] > first["t"] and later["x"] == pytest.approx([later["t"] - 5, later["t"]])
    assert int(text(driver, "received")) >= 50 and text(driver, "lost") == "0"
    assert "connected to" in text(driver, "link")
    until(driver, lambda d: text(d, "wake-p99").endswith(" us"), PAGE_S, "the loop statistics from the status")


def test_gains_set_in_the_page_are_applied_by_the_daemon_and_shown(driver, daemon):
    until(driver, lambda d: shows_state(d, "RUNNING"), PAGE_S, "the banner says RUNNING")
    fill_gains(driver, kp="5", ki="4", kd="0.6")
    driver.find_element("id", "gains-apply").click()
    result = until(driver, lambda d: text(d, "gains-result"), PAGE_S, "the daemon's answer")
    assert result.startswith("accepted: Kp=5 Ki=4 Kd=0.6 from cycle ") and "(revision 1)" in result
    with daemon.client() as client:
        assert client.gains()["gains"] == {"kp": 5.0, "ki": 4.0, "kd": 0.6}
        assert "(dashboard)" in client.gains()["origin"]  # the audit names the page's way in
    until(driver, lambda d: text(d, "active-gains") == "Kp=5 Ki=4 Kd=0.6", PAGE_S, "the active gains shown")


def test_a_rejected_gain_shows_the_daemons_reason(driver, daemon):
    until(driver, lambda d: shows_state(d, "RUNNING"), PAGE_S, "the banner says RUNNING")
    fill_gains(driver, kp="50")
    driver.find_element("id", "gains-apply").click()
    result = until(driver, lambda d: text(d, "gains-result"), PAGE_S, "the daemon's answer")
    assert result == "rejected: kp = 50.0 outside the allowed [2, 7]"
    with daemon.client() as client:
        assert client.gains()["gains"] == {"kp": 6.0, "ki": 4.4613, "kd": 0.5}


def test_a_fault_shows_its_banner_and_reset_clears_it(driver, endpoint, tmp_path):
    config = tmp_path / "fault.toml"
    config.write_text('[[sim.faults]]\nkind = "encoder-jump"\nat_s = 1.0\nrad = 0.5\n')
    without_daemon(driver)
    with running_daemon(tmp_path, "--config", str(config), "--listen", endpoint, endpoint=endpoint, state="FAULT"):
        until(driver, lambda d: shows_state(d, "FAULT"), PAGE_S, "the banner says FAULT")
        assert HALF_RADIAN_JUMP.match(text(driver, "fault").removeprefix("fault: "))
        assert "FAULT" in driver.find_element("id", "banner").get_attribute("class")
        driver.save_screenshot(str(tmp_path / "fault-banner.png"))
        driver.find_element("id", "cmd-start").click()
        until(driver, lambda d: text(d, "cmd-result").startswith("refused: start: not allowed in state FAULT"),
              PAGE_S, "start refused while the fault is latched")
        driver.find_element("id", "cmd-reset").click()
        until(driver, lambda d: shows_state(d, "IDLE"), PAGE_S, "the banner says IDLE after reset")
        assert text(driver, "fault") == "" and text(driver, "cmd-result").startswith("ok: ")


def test_the_page_finds_the_daemon_absent_then_started_stopped_and_started_again(driver, endpoint, tmp_path):
    without_daemon(driver)
    assert "daemon not reachable" in text(driver, "link")
    epochs = []
    for run in range(2):
        with running_daemon(tmp_path, "--listen", endpoint, endpoint=endpoint):
            until(driver, lambda d: shows_state(d, "RUNNING"), PAGE_S, f"RUNNING in run {run}")
            draw = until(driver, lambda d: (n := newest_draw(d)) and n["epoch"] not in epochs and n, PAGE_S,
                         f"the plot drawn from run {run}'s telemetry")
            until(driver, lambda d: newest_draw(d)["seq"] > draw["seq"], PAGE_S, f"the plot moving in run {run}")
            epochs.append(draw["epoch"])
        until(driver, lambda d: shows_state(d, "daemon not reachable"), PAGE_S, f"unreachable after run {run}")
    assert epochs[1] > epochs[0]


def test_a_gains_change_while_no_daemon_answers_says_so(driver, tmp_path):
    without_daemon(driver)
    fill_gains(driver, kp="5", ki="4", kd="0.6")
    driver.find_element("id", "gains-apply").click()
    result = until(driver, lambda d: text(d, "gains-result"), PAGE_S, "an answer")
    assert result == "not applied: daemon not reachable: the request was not sent"

