"""The training monitor's page in a real browser: headless Debian Chromium, driven by Debian's
/usr/bin/chromedriver through selenium (run by scripts/browser-test.sh, which installs them).

Finished runs side by side (`pickplace monitor A B`): the page loads both, draws every chart
and the lesson's figure; a screenshot of a chart's plot area holds drawn curves (pixel
variance and coloured pixels — and not once its series are switched off in the legend).

A live run (`pickplace train --monitor`): the page follows it, and its Stop training button
ends it as an interrupt with its files complete.
"""

import io
import json
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
from PIL import Image, ImageStat
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import WebDriverWait

ROOT = Path(__file__).resolve().parents[2]
BIN = os.environ.get("PICKPLACE_BIN", str(ROOT / "target" / "release" / "pickplace"))
OUT = Path(os.environ.get("PICKPLACE_BROWSER_OUT", ROOT / "target" / "browser-test"))
URL_RE = re.compile(r"http://127\.0\.0\.1:(\d+)/\?token=([0-9a-f]{32})")

# Without the background-networking flags Chromium's own connections are refused by the
# closed network and slow it down; --no-sandbox because the tests run as root.
CHROMIUM_FLAGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--window-size=1700,1300",
]


@pytest.fixture
def browser(tmp_path):
    options = webdriver.ChromeOptions()
    options.binary_location = "/usr/bin/chromium"
    for flag in CHROMIUM_FLAGS + [f"--user-data-dir={tmp_path / 'profile'}"]:
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=options)
    driver.set_page_load_timeout(60)
    yield driver
    driver.quit()


class Pickplace:
    """A `pickplace` process whose output is collected by threads; the monitor's URL is read
    from it. Ended (by its own pid) on exit if it is still running."""

    def __init__(self, *args):
        self.lines = []
        self.proc = subprocess.Popen(
            [BIN, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            text=True,
        )
        self.readers = [
            threading.Thread(target=self._read, args=(s,), daemon=True)
            for s in (self.proc.stdout, self.proc.stderr)
        ]
        for r in self.readers:
            r.start()

    def _read(self, stream):
        for line in stream:
            self.lines.append(line)

    def output(self):
        return "".join(self.lines)

    def url(self, timeout=120):
        deadline = time.time() + timeout
        while time.time() < deadline:
            m = URL_RE.search(self.output())
            if m:
                return m.group(0)
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"no monitor URL in the output:\n{self.output()}")

    def wait(self, timeout):
        code = self.proc.wait(timeout=timeout)
        for r in self.readers:
            r.join(timeout=10)
        return code

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def train(out, preset, *extra, holdout=0):
    done = subprocess.run(
        [BIN, "train", "--preset", preset, "--out", str(out), "--quiet", "--holdout", str(holdout), *extra],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    return out


def last_episode(run_dir):
    rows = (run_dir / "episodes.csv").read_text().strip().splitlines()
    return int(rows[-1].split(",")[0])


def pixels(png):
    image = Image.open(io.BytesIO(png)).convert("RGB")
    data = image.tobytes()
    return image, [data[i:i + 3] for i in range(0, len(data), 3)]


def drawn(png):
    """(variance of the grey levels, number of strongly coloured pixels) of a PNG screenshot.
    The plot area's own grid lines are grey; the curves are coloured."""
    image, rgb = pixels(png)
    variance = ImageStat.Stat(image.convert("L")).var[0]
    coloured = sum(1 for p in rgb if max(p) - min(p) > 60)
    print(f"drawn: {image.size[0]}x{image.size[1]} px, grey variance {variance:.0f}, "
          f"{coloured} coloured pixels")
    return variance, coloured


def full_page_screenshot(driver, path):
    path.parent.mkdir(parents=True, exist_ok=True)
    height = driver.execute_script("return document.documentElement.scrollHeight")
    width = driver.execute_script("return window.outerWidth")
    driver.set_window_size(width, height + 120)
    time.sleep(0.5)
    driver.save_screenshot(str(path))


def wait_for(driver, what, timeout=60):
    return WebDriverWait(driver, timeout, poll_frequency=0.1).until(lambda d: what(d))


def test_a_noisy_finished_run_shows_its_exact_gap_split(tmp_path, browser):
    run_dir = train(tmp_path / "noisy", "noisy-1obj", holdout=200)
    exact = json.loads((run_dir / "summary.json").read_text())["holdout"]["exact"]
    with Pickplace("monitor", str(run_dir), "--port", "0") as server:
        browser.get(server.url())
        line = wait_for(browser, lambda d: [e for e in d.find_elements(By.CSS_SELECTOR, ".exact-split")
                                            if e.is_displayed()])[0].text
        expected = (f"Exact, 200 held-out starts: agent {100 * exact['agent']['success_rate']:.2f} % · "
                    f"{exact['agent']['mean_steps']:.3f} steps")
        assert line.startswith(expected), line
        assert "Gap in steps: mask" in line and exact["objective"] in line, line


def test_finished_runs_side_by_side(tmp_path, browser):
    a = train(tmp_path / "fast", "fast-1obj")
    b = train(tmp_path / "lesson", "lesson-1obj-dqn")
    with Pickplace("monitor", str(a), str(b), "--port", "0") as server:
        url = server.url()
        # Without the token the page is refused.
        browser.get(url.split("?")[0])
        assert "wrong token" in browser.find_element(By.TAG_NAME, "body").text

        browser.get(url)
        runs = wait_for(browser, lambda d: len(d.find_elements(By.CSS_SELECTOR, ".run")) == 2
                        and d.find_elements(By.CSS_SELECTOR, ".run"))
        for run, folder in zip(runs, (a, b)):
            # Every episode arrived, the figure of the final agent's episode is drawn, and the
            # end is summary.json's.
            wait_for(browser, lambda d: run.get_attribute("data-episodes") == str(last_episode(folder)))
            wait_for(browser, lambda d: int(run.get_attribute("data-frames") or 0) >= 2)
            summary = (folder / "summary.json").read_text()
            reason = re.search(r'"kind":\s*"([a-z-]+)"', summary).group(1)
            assert run.get_attribute("data-status") == reason
            for chart in ("reward", "statistic", "success", "steps", "epsilon", "loss"):
                wait_for(browser, lambda d: run.find_elements(
                    By.CSS_SELECTOR, f'[data-chart="{chart}"] canvas'))
        stop = browser.find_element(By.ID, "stop")
        assert not stop.is_displayed(), "finished runs offer no Stop button"
        # Noise-free runs have no exact split (their held-out figures are exact already).
        for run in runs:
            assert not run.find_element(By.CSS_SELECTOR, ".exact-split").is_displayed()

        # Not hovered, every legend shows the latest values (uPlot's own shows "--"), and the
        # steps panel says what it shows.
        for run in runs:
            values = [v.text for v in run.find_elements(By.CSS_SELECTOR, ".u-legend .u-value")]
            assert values and all(v not in ("", "--") for v in values), values
            caption = run.find_element(By.CSS_SELECTOR, '[data-chart="steps"] figcaption').text
            assert caption == "Evaluation mean steps per episode", caption

        # The plot area of each run's reward chart holds drawn curves.
        browser.execute_script("window.scrollTo(0, 0)")
        for k, run in enumerate(runs):
            plot = run.find_element(By.CSS_SELECTOR, '[data-chart="reward"] .u-over')
            variance, coloured = drawn(plot.screenshot_as_png)
            assert variance > 100 and coloured > 500, (k, variance, coloured)

        # Control: with its four series switched off in the legend, the same plot area is grid
        # only — the check above fails on it.
        legend = runs[1].find_elements(By.CSS_SELECTOR, '[data-chart="reward"] .u-legend .u-series')
        for item in legend[1:]:
            item.click()
        plot = runs[1].find_element(By.CSS_SELECTOR, '[data-chart="reward"] .u-over')
        wait_for(browser, lambda d: drawn(plot.screenshot_as_png)[1] < 50)
        variance, coloured = drawn(plot.screenshot_as_png)
        assert variance < 100, variance
        for item in legend[1:]:
            item.click()

        # The lesson's figure: a black arm and coloured objects and targets on white.
        canvas = runs[0].find_element(By.CSS_SELECTOR, ".env-canvas")
        black = sum(1 for p in pixels(canvas.screenshot_as_png)[1] if max(p) < 40)
        variance, coloured = drawn(canvas.screenshot_as_png)
        assert black > 500 and coloured > 300 and variance > 200, (black, coloured, variance)

        full_page_screenshot(browser, OUT / "finished-runs.png")


def test_live_training_stopped_from_the_page(tmp_path, browser):
    """`pickplace train --preset lesson-2obj-her --monitor --port 0` (3,000 episodes, far from
    done within this test): the page's episode count rises, Stop training ends the run as an
    interrupt — exit code 130, summary.json's stop reason "interrupted" before the last
    episode, and every file of the run folder written."""
    out = tmp_path / "live"
    with Pickplace("train", "--preset", "lesson-2obj-her", "--monitor", "--port", "0",
                   "--out", str(out), "--holdout", "100") as run:
        browser.get(run.url())
        page = wait_for(browser, lambda d: d.find_elements(By.CSS_SELECTOR, ".run"))[0]
        # The curves update: the episode count shown rises, and the charts are drawn.
        first = int(wait_for(browser, lambda d: int(page.get_attribute("data-episodes")) > 0
                             and page.get_attribute("data-episodes"), timeout=120))
        wait_for(browser, lambda d: int(page.get_attribute("data-episodes")) > first + 10, timeout=120)
        wait_for(browser, lambda d: page.find_elements(By.CSS_SELECTOR, '[data-chart="reward"] canvas'))
        assert page.get_attribute("data-status") == "running"
        time.sleep(1.0)  # a few more polls, so the curves have several updates behind them
        plot = page.find_element(By.CSS_SELECTOR, '[data-chart="reward"] .u-over')
        variance, coloured = drawn(plot.screenshot_as_png)
        assert variance > 100 and coloured > 500, (variance, coloured)
        full_page_screenshot(browser, OUT / "live-run.png")

        stop = browser.find_element(By.ID, "stop")
        assert stop.is_displayed() and stop.is_enabled()
        shown_before_stop = int(page.get_attribute("data-episodes"))
        stop.click()
        code = run.wait(timeout=300)
        output = run.output()
        assert code == 130, output
        # The page saw the end before the server went (the process lingers for it).
        wait_for(browser, lambda d: page.get_attribute("data-status") == "interrupted", timeout=10)

    summary = json.loads((out / "summary.json").read_text())
    assert summary["stop"]["kind"] == "interrupted", summary["stop"]
    max_episodes = 3000  # the lesson's MaxEpisodes, lesson-2obj-her's config
    assert f"max_episodes = {max_episodes}" in (out / "config.toml").read_text()
    assert shown_before_stop <= summary["episodes"] < max_episodes, summary["episodes"]
    assert last_episode(out) == summary["episodes"]
    for name in ("agent/agent.safetensors", "agent/agent.json", "episodes.csv",
                 "evaluations.csv", "config.toml", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "evaluations.csv").read_text().count("\n") >= 2  # header and evaluations
    assert summary["holdout"]["episodes"] == 100


def test_kept_page_after_training(tmp_path, browser):
    """`pickplace train --monitor --monitor-keep` (as at a terminal): once training has ended
    the page stays, saying it is kept open until Ctrl-C; Ctrl-C (SIGINT) then ends the process
    at once with the run's exit code, 0, and the page shows the connection lost."""
    out = tmp_path / "kept"
    with Pickplace("train", "--preset", "fast-1obj", "--monitor", "--monitor-keep", "--port", "0",
                   "--out", str(out), "--holdout", "0", "--quiet") as run:
        browser.get(run.url())
        page = wait_for(browser, lambda d: d.find_elements(By.CSS_SELECTOR, ".run"))[0]
        wait_for(browser, lambda d: page.get_attribute("data-status") not in ("running", "stopping"),
                 timeout=120)
        notice = browser.find_element(By.ID, "notice")
        wait_for(browser, lambda d: notice.is_displayed() and "Ctrl-C" in notice.text)
        assert "stays open" in run.output()
        assert run.proc.poll() is None, "the process waits for Ctrl-C"
        time.sleep(0.6)
        full_page_screenshot(browser, OUT / "kept-page.png")
        run.proc.send_signal(signal.SIGINT)
        sent = time.time()
        assert run.wait(timeout=10) == 0, run.output()
        assert time.time() - sent < 2
        conn = browser.find_element(By.ID, "conn")
        wait_for(browser, lambda d: "lost" in conn.get_attribute("class"), timeout=10)
