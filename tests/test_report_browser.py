"""report.html as a reader sees it: headless Chromium (Selenium) at 1280 and 800 px, and in print.

Checks, on the report of a short ``quadblf reproduce``: no table wider than
the viewport at 1280 px and no sideways scrolling of the page at 1280 or
800 px; every image decoded (``naturalWidth > 0``), one per PNG figure and GIF
animation on disk; the animations play (two screenshots a second apart
differ); no console errors; in print layout (A4) no table wider than its
container, and the PDF that Chromium prints keeps every column (each table
cell's text is found in the text ``pdftotext`` extracts).

Screenshots (PNG at 1280 and 800 px), the PDF and its first pages as PNG are
written to :data:`SHOTS` (``build/report-browser/``, or ``$QUADBLF_SCREENSHOTS``).
Needs ``chromium``, ``chromium-driver`` and ``poppler-utils`` (``.ci/run``
installs them where missing) and ``selenium`` (the ``test`` extra).
"""

from __future__ import annotations

import base64
import html
import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from quadblf.cli import main

webdriver = pytest.importorskip("selenium.webdriver")

SHOTS = Path(
    os.environ.get(
        "QUADBLF_SCREENSHOTS", Path(__file__).resolve().parent.parent / "build" / "report-browser"
    )
)
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
PDFTOTEXT = shutil.which("pdftotext")

pytestmark = pytest.mark.skipif(
    not (CHROMIUM and DRIVER and PDFTOTEXT),
    reason="needs chromium, chromium-driver and pdftotext (apt-get install chromium "
    "chromium-driver poppler-utils; .ci/run does)",
)

# every table, its width against its container and the viewport, and each cell's text
TABLES_JS = """
return Array.from(document.querySelectorAll('table')).map(t => {
  const r = t.getBoundingClientRect();
  const box = t.parentElement;
  const b = box.getBoundingClientRect();
  let h = (t.closest('.tablewrap') || t).previousElementSibling;
  while (h && !/^H[1-6]$/.test(h.tagName)) h = h.previousElementSibling;
  return {left: r.left, right: r.right, width: t.scrollWidth,
          container: box.clientWidth, box_left: b.left, box_right: b.right,
          box_scroll: box.scrollWidth, section: h ? h.textContent.slice(0, 60) : '',
          cells: Array.from(t.querySelectorAll('th,td')).map(c => c.innerText)};
});
"""
MARGIN_PX = 2
"""Sub-pixel rounding allowed between a table's edge and its container's."""


def _overflowing(tables: list[dict]) -> list[tuple[str, float, float]]:
    """The tables wider than their box (section, table width, box width): a table that
    sticks out, or one whose scroll container hides a part of it."""
    return [
        (t["section"], max(t["width"], t["right"] - t["box_left"]), t["container"])
        for t in tables
        if t["width"] > t["container"] + MARGIN_PX
        or t["right"] > t["box_right"] + MARGIN_PX
        or t["box_scroll"] > t["container"] + MARGIN_PX
    ]


PAGE_JS = """
return {inner: window.innerWidth, client: document.documentElement.clientWidth,
        scroll: document.documentElement.scrollWidth};
"""
IMAGES_JS = """
return Array.from(document.images).map(i => ({ok: i.complete && i.naturalWidth > 0,
  w: i.naturalWidth, alt: i.alt}));
"""


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("browser") / "study"
    assert main(["reproduce", "--duration", "5", "--out", str(out)]) == 0  # animations: default
    return out


def test_report_words_follow_the_study(report):
    raw = (report / "report.html").read_text(encoding="utf-8")
    page = html.unescape(raw.replace("<wbr>", ""))  # the tables' break opportunities
    table2 = (report / "tables" / "table2.md").read_text(encoding="utf-8")
    # Table II's note gives this study's 5-s runs, and says the paper's are 30 s
    for text in (page, table2):
        assert "whole 5-s run" in text and "whole 30-s" not in text
        assert "The paper's values are over its 30-s runs" in text
    # the claims' reason gives the bounds in words and units, never a dict of radians
    claims = (report / "tables" / "claims.md").read_text(encoding="utf-8").replace("\\|", "|")
    for text in (page, claims):
        assert "|e_φ| < π/10 (18°)" in text
        assert "{'phi'" not in text and "0.314159" not in text.split("Settings of every run")[0]


@pytest.fixture(scope="module")
def browser():
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    opts = Options()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        opts.add_argument(arg)
    opts.add_argument("--window-size=1280,900")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    drv = webdriver.Chrome(service=Service(DRIVER), options=opts)
    yield drv
    drv.quit()


def _viewport(drv, width: int, height: int = 900) -> None:
    drv.execute_cdp_cmd(
        "Emulation.setDeviceMetricsOverride",
        {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
    )


def _shoot(drv, name: str, anchor_text: str | None = None) -> Path:
    if anchor_text is not None:
        drv.execute_script(
            "const h = Array.from(document.querySelectorAll('h2,h3'))"
            ".find(e => e.textContent.startsWith(arguments[0]));"
            "if (!h) throw new Error('no heading ' + arguments[0]);"
            "h.scrollIntoView();",
            anchor_text,
        )
    SHOTS.mkdir(parents=True, exist_ok=True)
    path = SHOTS / f"{name}.png"
    png = drv.execute_cdp_cmd("Page.captureScreenshot", {"format": "png"})["data"]
    path.write_bytes(base64.b64decode(png))
    return path


def _n_files(study: Path, pattern: str) -> int:
    manifest = json.loads((study / "manifest.json").read_text())
    variants = {e["variant"] for e in manifest["runs"]}
    return sum(len(list((study / v).glob(pattern))) for v in variants)


def test_report_fits_renders_and_prints_every_column(report, browser):
    drv = browser
    url = (report / "report.html").resolve().as_uri()
    drv.get(url)
    drv.get_log("browser")  # start the console log empty for this page
    drv.refresh()

    sections = [
        "Summary",
        "Contents",
        "Runs",
        "Table II",
        "The paper's controllers beside the baselines",
        "Keeping inside the bounds",
        "The flights in 3-D",
        "Figures",
    ]
    for width in (1280, 800):  # every table fits; the page never scrolls sideways
        _viewport(drv, width)
        # the report answers first: the verdicts are on the first screen
        top = drv.execute_script(
            "window.scrollTo(0, 0);"
            "return document.querySelector('section.summary table.verdicts')"
            ".getBoundingClientRect().top;"
        )
        assert 0 < top < 900, (width, top)
        page = drv.execute_script(PAGE_JS)
        assert page["inner"] == width
        # the page itself never scrolls sideways; a table may scroll only inside its container
        assert page["scroll"] <= page["client"], (width, page)
        tables = drv.execute_script(TABLES_JS)
        assert len(tables) >= 6
        if width == 1280:  # nothing clipped: no table wider than its box, none scrolled
            assert not _overflowing(tables)
            assert all(t["right"] <= width for t in tables)
        _shoot(drv, f"{width}_top")
        for s in sections:
            _shoot(drv, f"{width}_{s.split()[0].lower()}_{len(s)}", s)

    images = drv.execute_script(IMAGES_JS)
    n_png, n_gif = _n_files(report, "figures/*.png"), _n_files(report, "animations/*.gif")
    assert n_png > 30 and n_gif == 3  # one animation per controller of the paper's three
    n_bounds = len(list((report / "bounds" / "figures").glob("*.png")))  # the margins figure
    assert n_bounds == 1
    assert len(images) == n_png + n_gif + n_bounds
    bad = [i["alt"] for i in images if not i["ok"]]
    assert not bad, bad

    # the animations play: the same element, screenshot twice a second apart, differs
    anims = drv.find_elements("css selector", "figure.animation img")
    assert len(anims) == n_gif
    drv.execute_script("arguments[0].scrollIntoView();", anims[0])
    first = anims[0].screenshot_as_png
    time.sleep(1.2)
    later = anims[0].screenshot_as_png
    SHOTS.mkdir(parents=True, exist_ok=True)
    (SHOTS / "animation_a.png").write_bytes(first)
    (SHOTS / "animation_b.png").write_bytes(later)
    assert first != later

    errors = [e for e in drv.get_log("browser") if e["level"] == "SEVERE"]
    assert not errors, errors

    # print layout: A4 portrait minus 12 mm margins is 186 mm = 703 CSS px wide
    drv.execute_cdp_cmd("Emulation.setEmulatedMedia", {"media": "print"})
    _viewport(drv, 703)
    for t in drv.execute_script(TABLES_JS):
        assert t["width"] <= t["container"], ("print", t["section"])
    drv.execute_cdp_cmd("Emulation.setEmulatedMedia", {"media": ""})
    cells = [c for t in drv.execute_script(TABLES_JS) for c in t["cells"]]

    pdf = base64.b64decode(
        drv.execute_cdp_cmd(
            "Page.printToPDF", {"preferCSSPageSize": True, "printBackground": True}
        )["data"]
    )
    SHOTS.mkdir(parents=True, exist_ok=True)
    pdf_path = SHOTS / "report.pdf"
    pdf_path.write_bytes(pdf)
    text = subprocess.run(
        [PDFTOTEXT, "-raw", str(pdf_path), "-"], check=True, capture_output=True, text=True
    ).stdout
    if shutil.which("pdftoppm"):
        subprocess.run(
            [
                "pdftoppm",
                "-png",
                "-r",
                "70",
                "-f",
                "1",
                "-l",
                "4",
                str(pdf_path),
                str(SHOTS / "pdf"),
            ],
            check=True,
        )
    flat = "".join(text.split())
    missing = []
    for c in cells:
        words = c.split()
        # every cell's first word (a whole number, name or verdict) is in the printed text
        if words and words[0] not in flat:
            missing.append(c)
    assert not missing, missing[:20]


MIN_SLACK = 0.05
"""Part of its box a table's narrowest layout leaves free at 1280 px."""

NARROWEST_JS = """
return Array.from(document.querySelectorAll('table')).map(t => {
  t.style.width = 'min-content';  // every text wrapped wherever it may, numbers whole
  const narrowest = t.scrollWidth;
  t.style.width = '';
  let h = (t.closest('.tablewrap') || t).previousElementSibling;
  while (h && !/^H[1-6]$/.test(h.tagName)) h = h.previousElementSibling;
  return {narrowest: narrowest, container: t.parentElement.clientWidth,
          section: h ? h.textContent.slice(0, 60) : ''};
});
"""


def test_every_table_fits_at_1280_px_with_room_to_spare(report, browser):
    # this short study's tables fit at 1280 px, but the 30-s study's baselines table, with
    # other numbers, was 7 px wider than its box (its last column clipped): a table that
    # only just fits one study's numbers does not fit another's. Each table, laid out as
    # narrow as it can be (text wrapped at every space, numbers never broken), must leave
    # MIN_SLACK of its box free.
    drv = browser
    drv.get((report / "report.html").resolve().as_uri())
    _viewport(drv, 1280)
    tables = drv.execute_script(NARROWEST_JS)
    assert len(tables) >= 6
    tight = [
        (t["section"], t["narrowest"], t["container"])
        for t in tables
        if t["narrowest"] > (1 - MIN_SLACK) * t["container"]
    ]
    assert not tight
