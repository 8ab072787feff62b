"""`ufmd dashboard` as a subprocess and Debian's headless Chromium driving its page (Selenium
through the system's chromedriver: nothing is downloaded), for tests/test_dashboard_browser.py
and bench/dashboard.py."""

from __future__ import annotations

import re
import select
import shutil
import time
from pathlib import Path
from typing import Any, Callable

from daemon_process import UfmdProcess

CHROMIUM = ("chromium", "chromedriver")  # Debian's chromium and chromium-driver (.ci/run installs them)
WINDOW = (1300, 1500)


def missing_browser() -> str:
    """Why the page cannot be driven here, or "" when it can."""
    try:
        import selenium  # noqa: F401  (the dev extra)
    except ImportError:
        return "selenium is not installed (pip install -e '.[dev]')"
    absent = [name for name in CHROMIUM if shutil.which(name) is None]
    return f"{' and '.join(absent)} not installed (apt-get install chromium chromium-driver)" if absent else ""


def open_browser():
    """Headless Chromium (as root it needs --no-sandbox), one window of WINDOW pixels."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     f"--window-size={WINDOW[0]},{WINDOW[1]}"):
        options.add_argument(argument)
    return webdriver.Chrome(options=options, service=Service(executable_path=shutil.which("chromedriver")))


class DashboardProcess(UfmdProcess):
    """`ufmd dashboard --port 0` against `endpoint`; `url` is what it printed it serves."""

    def __init__(self, endpoint: str, log_path: Path, *extra: str, start_deadline_s: float = 20.0) -> None:
        super().__init__(["dashboard", "--connect", endpoint, "--port", "0", *extra], log_path, pipe_stdout=True)
        self.url = self._served_url(start_deadline_s)

    def _served_url(self, deadline_s: float) -> str:
        end = time.monotonic() + deadline_s
        while time.monotonic() < end:
            ready, _, _ = select.select([self.proc.stdout], [], [], max(0.0, end - time.monotonic()))
            line = self.proc.stdout.readline() if ready else ""
            match = re.search(r"(http://\S+/)", line)
            if match:
                return match.group(1)
            if self.proc.poll() is not None:
                break
        self.stop()
        raise AssertionError(f"the dashboard did not say where it serves within {deadline_s} s:\n{self.output()}")


def until(driver, condition: Callable[[Any], Any], timeout_s: float, what: str) -> Any:
    """`condition(driver)`'s first true value, polled every 50 ms; AssertionError after `timeout_s`."""
    from selenium.common.exceptions import TimeoutException
    from selenium.webdriver.support.ui import WebDriverWait

    try:
        return WebDriverWait(driver, timeout_s, poll_frequency=0.05).until(condition)
    except TimeoutException:
        raise AssertionError(f"not within {timeout_s:g} s: {what}") from None


def select_option(driver, element_id: str, value: str) -> None:
    from selenium.webdriver.support.ui import Select

    Select(driver.find_element("id", element_id)).select_by_value(value)
