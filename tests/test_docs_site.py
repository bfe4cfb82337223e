"""The documentation site builds with ``mkdocs build --strict``, tutorials executed.

``--strict`` turns every warning into a failure: a broken link or anchor, a page
of ``docs/`` left out of the navigation, a docstring mkdocstrings cannot read,
and a tutorial block that raises (markdown-exec reports it as a warning). The
checks below then read the built HTML: every page of ``docs/`` is there, the
API reference has an entry for every public name of the modules it documents
(the names taken from the modules' ``__all__`` at run time, not from the site),
and the tutorials hold what their code printed and drew.
"""

from __future__ import annotations

import html
import importlib
import inspect
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

# the modules whose public names the API reference must list (every page's ::: targets)
API_MODULES = (
    "quadblf",
    "quadblf.sim.single",
    "quadblf.sim.settings",
    "quadblf.results.result",
    "quadblf.results.status",
    "quadblf.results.io",
    "quadblf.results.batch",
    "quadblf.results.table",
    "quadblf.sim.batch",
    "quadblf.control",
    "quadblf.references",
    "quadblf.model.parameters",
    "quadblf.model.dynamics",
    "quadblf.model.constraints",
    "quadblf.results.metrics",
    "quadblf.model.disturbances",
    "quadblf.model.wind",
    "quadblf.plots",
    "quadblf.animation",
    "quadblf.sweep",
    "quadblf.experiments",
    "quadblf.errors",
    "quadblf.files",
    "quadblf.tune",
    "quadblf.envs",
    "quadblf.sim.gpu",
    "quadblf.bridges.rotorpy",
)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    # the tutorials run in this interpreter's environment (the quadblf under test)
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-8000:]
    return out


def _text(page: Path) -> str:
    """The visible text of a built page's article (SVG figures dropped)."""
    s = page.read_text(encoding="utf-8")
    s = s[s.find("<article") : s.rfind("</article>")]
    s = re.sub(r"<svg.*?</svg>", " ", s, flags=re.S)
    return html.unescape(re.sub(r"<[^>]+>", "", s))


def test_every_docs_page_is_built(site):
    pages = sorted(p.relative_to(DOCS) for p in DOCS.rglob("*.md"))
    assert len(pages) > 25  # the user guide, background pages, tutorials, API pages
    for md in pages:
        # mkdocs' directory URLs: docs/a/b.md -> a/b/index.html, docs/a/index.md -> a/index.html
        built = site / (md.parent if md.name == "index.md" else md.with_suffix("")) / "index.html"
        assert built.is_file(), f"{md} was not built"
    for img in (DOCS / "figures").glob("*.png"):
        assert (site / "figures" / img.name).is_file()


def _public_names(module_name: str) -> list[tuple[str, str]]:
    """(anchor ids that may document it, name) for the functions and classes of ``__all__``."""
    mod = importlib.import_module(module_name)
    out = []
    for name in mod.__all__:
        obj = getattr(mod, name)
        obj = getattr(obj, "py_func", obj)  # a numba kernel documents its Python function
        if inspect.isclass(obj) or inspect.isfunction(obj):
            out.append((name, {f"{module_name}.{name}", f"{obj.__module__}.{name}"}))
    return out


def test_api_reference_lists_every_public_function_and_class(site):
    ids = set()
    for page in (site / "api").rglob("index.html"):
        ids |= set(re.findall(r'id="(quadblf[\w.]*)"', page.read_text(encoding="utf-8")))
    missing = []
    n = 0
    for module_name in API_MODULES:
        for name, anchors in _public_names(module_name):
            n += 1
            if not anchors & ids:
                missing.append(f"{module_name}.{name}")
    assert n > 120
    assert not missing, f"not in the API reference: {missing}"
    # a documented function shows its numpydoc sections as rendered sections
    sim = (site / "api" / "simulation" / "index.html").read_text(encoding="utf-8")
    i = sim.index('id="quadblf.sim.single.simulate"')
    assert "Parameters" in sim[i : i + 20000] and "Returns" in sim[i : i + 20000]


def test_tutorials_ran_and_show_their_output(site):
    first = _text(site / "tutorials" / "getting-started" / "index.html")
    # printed by the code on the page: a completed 12-s run, then the paper gains' failure
    assert "completed - completed at t = 12 s" in first
    assert re.search(r"barrier_left - the theta error [\d.]+ reached its barrier at t = ", first)
    assert re.search(r"RMSE\s+x: \d", first)
    batch = _text(site / "tutorials" / "batch" / "index.html")
    assert "identical states: True" in batch
    assert "12 runs; masses (g):" in batch
    custom = _text(site / "tutorials" / "custom-controller" / "index.html")
    assert re.search(r"pd_hover: completed, RMSE x \d", custom)
    assert "refused: gains.kp_xy = -1.0" in custom
    assert "def pd_hover_eval(" in custom  # the example file, included as it is
    for page, n_figures in (("getting-started", 2), ("batch", 1), ("custom-controller", 1)):
        raw = (site / "tutorials" / page / "index.html").read_text(encoding="utf-8")
        article = raw[raw.find("<article") : raw.rfind("</article>")]
        assert article.count("<svg") >= n_figures, page
        assert "Traceback" not in article, page
