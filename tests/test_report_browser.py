"""The report in a real browser (headless Chromium through Playwright): it renders with no console
error and no failed request, a click on a column header re-sorts the table, every image loads, the
picture viewer opens and closes, the job filter filters, and a screenshot is not blank.

Needs the system's Chromium (Debian: ``apt-get install -y chromium``; ``.ci/run`` installs it when it
is missing) and Playwright's Python package (the ``test`` extra; never ``playwright install``, which
downloads a browser). Without them the test is skipped with the reason, and fails instead when
``CI`` or ``DSBENCH_REQUIRE_BROWSER=1`` is set: CI must not pass without having looked.
``DSBENCH_CHROMIUM`` names another Chromium or Chrome binary.
"""

import importlib.util
import json
import os
import shutil
import time

import numpy as np
import pytest
from PIL import Image

from dsbench import cli
from dsbench.baseline import LinearDS
from dsbench.loaders import load_path
from dsbench.results import ResultsStore
from dsbench.runner import Job, _row
from dsbench.testing import write_toy_dataset

#: flags that keep Chromium from reaching for the (closed) network and stalling
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage"]
HOW = ("install Chromium (Debian/Ubuntu: `apt-get install -y chromium`; .ci/run does it when it can) and "
       "Playwright (`pip install -e '.[test]'`, never `playwright install`), or set DSBENCH_CHROMIUM=/path/to/chromium")


def chromium() -> str:
    """The browser binary, or skip (fail in CI) saying what is missing and how to install it."""
    required = bool(os.environ.get("CI")) or os.environ.get("DSBENCH_REQUIRE_BROWSER") == "1"
    missing = None
    if importlib.util.find_spec("playwright") is None:
        missing = "the Python package playwright is not installed"
    path = os.environ.get("DSBENCH_CHROMIUM") or next(
        (p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")) if p), None)
    if missing is None and not path:
        missing = "no Chromium binary found (chromium, chromium-browser, google-chrome)"
    if missing:
        message = f"report browser test: {missing}; {HOW}"
        if required:
            pytest.fail(message + " (CI or DSBENCH_REQUIRE_BROWSER=1 is set: this test must run)", pytrace=False)
        pytest.skip(message)
    return path


def fake_store(root):
    """A store as the runner writes it, fast: real linear models on two toy datasets, metrics made up
    (three entries whose dtw order differs from their alphabetical order) and one failed job."""
    store = ResultsStore(root / "results")
    rng = np.random.default_rng(0)
    for name, n_demos in (("toy", 3), ("toy_wide", 4)):
        folder = write_toy_dataset(root / name, n_demos=n_demos)
        demos = load_path(str(folder))
        for params, dtw in (({}, 30.0), ({"margin": 0.5}, 10.0), ({"margin": 0.05}, 20.0)):
            model = LinearDS(**params).fit(demos).save(root / "m.npz")
            values = (dtw + rng.uniform(-2, 2, n_demos)).tolist()
            metrics = {"dtw": {"mean": float(np.mean(values)), "std": float(np.std(values)), "values": values, "unit": "mm"},
                       "rmse": {"mean": dtw / 3, "std": 0.1, "values": [dtw / 3] * n_demos, "unit": "mm"}}
            result = {"status": "ok", "metrics": metrics, "model_bytes": model.read_bytes(), "params_full": params}
            store.write_row(_row(Job("linear", str(folder.resolve()), 0, params), result, 0.5, store))
    failed = {"status": "failed", "error": "RuntimeError: diverged at step 3"}
    store.write_row(_row(Job("boom", str((root / "toy").resolve()), 0), failed, 0.1, store))
    return store.root


@pytest.fixture(scope="module")
def binary():
    return chromium()  # first: without a browser, nothing is built


@pytest.fixture(scope="module")
def page_url(binary, tmp_path_factory):
    root = tmp_path_factory.mktemp("browser")
    out = root / "site"
    assert cli.main(["report", "--results", str(fake_store(root)), "-o", str(out), "-j", "1", "-q"]) == 0
    return (out / "index.html").as_uri(), root


def texts(page, selector):
    return [t.strip() for t in page.locator(selector).all_inner_texts()]


def test_the_report_in_headless_chromium(binary, page_url, tmp_path):
    from playwright.sync_api import sync_playwright

    url, root = page_url
    errors, failed = [], []
    with sync_playwright() as p:
        try:
            browser = p.chromium.launch(executable_path=binary, args=CHROMIUM_ARGS, timeout=60_000)
        except Exception as exc:  # a browser that is there but does not start is a failure, not a skip
            pytest.fail(f"Chromium at {binary} does not start: {exc}")
        try:
            page = browser.new_page(viewport={"width": 1360, "height": 900})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("requestfailed", lambda r: failed.append(r.url))
            t0 = time.perf_counter()
            page.goto(url, wait_until="load", timeout=30_000)
            assert time.perf_counter() - t0 < 5.0, "the page took more than 5 s to load"

            # the leaderboard in rank order (dtw decides), then sorted by a click on a column header
            entries = "#leaderboard-table tbody tr td.name .entry"
            assert texts(page, entries) == ["linear[margin=0.5]", "linear[margin=0.05]", "linear", "boom"]
            learner = page.locator("#leaderboard-table thead th", has_text="learner")
            learner.click()
            assert texts(page, entries) == ["boom", "linear", "linear[margin=0.05]", "linear[margin=0.5]"]
            assert learner.get_attribute("aria-sort") == "ascending"
            learner.click()
            assert texts(page, entries) == ["linear[margin=0.5]", "linear[margin=0.05]", "linear", "boom"]
            dtw = page.locator("#leaderboard-table thead th", has_text="dtw")
            dtw.click()
            dtw.click()  # descending: the entry without a value (boom failed) stays last either way
            assert texts(page, entries) == ["linear", "linear[margin=0.05]", "linear[margin=0.5]", "boom"]

            # every image loads (they load lazily: scroll each into view)
            images = page.locator("figure img")
            assert images.count() == 2
            for i in range(images.count()):
                images.nth(i).scroll_into_view_if_needed()
            figures = "Array.from(document.querySelectorAll('figure img'))"
            page.wait_for_function(f"{figures}.every(i => i.complete)", timeout=10_000)
            sizes = page.evaluate(f"{figures}.map(i => [i.naturalWidth, i.naturalHeight])")
            assert all(w > 100 and h > 100 for w, h in sizes), sizes

            # a thumbnail opens its full-size picture; Escape closes it
            page.locator("a.zoom").first.click()
            box = page.locator("#lightbox")
            assert box.is_visible()
            page.wait_for_function("document.querySelector('#lightbox img').complete", timeout=10_000)
            full = page.evaluate("document.querySelector('#lightbox img').naturalWidth")
            assert full > max(w for w, _ in sizes)
            page.keyboard.press("Escape")
            assert not box.is_visible()

            # the job filter
            page.locator("input.filter").fill("boom")
            assert texts(page, "#jobs-table tbody tr:not([hidden]) td.name") == ["boom"]
            page.locator("input.filter").fill("")

            page.evaluate("window.scrollTo(0, 0)")
            shot = tmp_path / "report.png"
            page.screenshot(path=str(shot))
        finally:
            browser.close()
    assert not errors, f"console errors: {errors}"
    assert not failed, f"requests that failed: {failed}"
    image = Image.open(shot).convert("RGB")
    colours = len(image.getcolors(1 << 24))
    assert np.asarray(image).std() > 20 and colours > 100, f"the screenshot is blank ({colours} colours)"
    jobs = json.loads(next((root / "site" / "jobs").glob("*.json")).read_text())
    assert "params_full" in jobs
