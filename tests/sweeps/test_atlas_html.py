"""``atlas.html`` in a real headless browser (Debian's Chromium through Playwright): the page
loads without a console error or a failed request, every figure is decoded and displayed
(``naturalWidth > 0``), and its summary table holds one row per variant, named, with the
numbers of ``summary.csv``. A missing browser or Playwright is a failure, not a skip: CI
installs both (``.ci/run``)."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.output_names import ATLAS_FIGURES
from tests.sweeps.conftest import SCENARIO

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
SETS = [
    "sweep.grid={translation_m=[0.05, 0.15], rotation_deg=[5, 20, 40], per_cell=2}",
    "sweep.chunk=6",
    "sweep.require_visible=true",
    "simulation.iterations=300",
]
VARIANTS = ["", "fast=control.gain=1.5", 'sphere=scheme="ibvs-sphere"']


def _browser() -> str:
    """The Chromium executable; fails (never skips) when it is not installed."""
    found = CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium")
    if found is None:
        pytest.fail(f"no Chromium at {CHROMIUM}: install it (apt-get install -y chromium), as .ci/run does")
    return found


@pytest.fixture(scope="module")
def atlas(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("atlas-html")
    args = ["sweep", SCENARIO, "--out", str(tmp / "sweep"), "--workers", "0", "--quiet"]
    for item in SETS:
        args += ["--set", item]
    for v in VARIANTS:
        args += ["--variant", v]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    result = CliRunner().invoke(app, ["atlas", str(tmp / "sweep"), "--out", str(tmp / "atlas")])
    assert result.exit_code == 0, result.output
    return tmp / "atlas"


def test_atlas_html_in_a_headless_browser(atlas: Path) -> None:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.fail("playwright is not installed: pip install -e '.[test]'")
    page_file = atlas / "atlas.html"
    text = page_file.read_text(encoding="utf-8")
    assert "http://" not in text and "https://" not in text and "<script" not in text  # self-contained
    with (atlas / "summary.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    errors: list[str] = []
    failed: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=_browser(), args=ARGS)
        try:
            page = browser.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("requestfailed", lambda r: failed.append(r.url))
            page.goto(page_file.as_uri())
            page.wait_for_load_state("load")
            images = page.eval_on_selector_all(
                "figure img",
                "els => els.map(e => [e.closest('figure').id, e.complete, e.naturalWidth, e.naturalHeight,"
                " e.getBoundingClientRect().width])",
            )
            cells = page.eval_on_selector_all(
                "#summary tbody tr.variant",
                "trs => trs.map(tr => Array.from(tr.cells).map(td => td.textContent.trim()))",
            )
            settings = page.inner_text("#settings")
        finally:
            browser.close()
    assert errors == [] and failed == []
    assert [i[0] for i in images] == list(ATLAS_FIGURES)
    for fig_id, complete, width, height, shown in images:
        assert complete and width > 0 and height > 0 and shown > 0, fig_id
    assert len(cells) == len(VARIANTS) == len(rows)
    assert [c[0] for c in cells] == ["ibvs-points (base)", "fast", "sphere"] == [r["variant"] for r in rows]
    for c, r in zip(cells, rows, strict=True):
        assert c[1] == r["trials"] == "12" and c[2] == r["converged"]
        low, high = float(r["ci95_low"]), float(r["ci95_high"])
        assert c[4] == f"{100 * low:.1f} % – {100 * high:.1f} %"
    assert "ibvs-perspective" in settings and "per_cell" in settings
