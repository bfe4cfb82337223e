"""A fact lives in one place (issue 25, item 5): statuses, tracking verdicts,
controller labels and colours, the built-in controller list, the preset's name.

The checks read the sources (``ast``) or render what a user sees (a legend, a
table) and compare with the registry and the enums, so a copy that drifts from
them fails here.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from quadblf.results.status import Status, Tracking

SRC = Path(__file__).resolve().parents[1] / "src" / "quadblf"
STATUS_FILE = SRC / "results" / "status.py"
WORDS = {s.value for s in Status} | {t.value for t in Tracking}


def _compared_literals(tree: ast.AST):
    """String constants that a comparison (``==``, ``!=``, ``in``) tests a value against."""
    for node in ast.walk(tree):
        if not isinstance(node, ast.Compare):
            continue
        for side in (node.left, *node.comparators):
            items = side.elts if isinstance(side, ast.Tuple | ast.List | ast.Set) else [side]
            for item in items:
                if isinstance(item, ast.Constant) and isinstance(item.value, str):
                    yield node.lineno, item.value


def test_no_status_or_verdict_is_compared_as_a_string_literal():
    """Statuses and tracking verdicts are compared through the enums, never retyped:
    every ``x == "completed"`` outside ``results/status.py`` is a copy of the fact."""
    found = []
    for f in sorted(SRC.rglob("*.py")):
        if f == STATUS_FILE:
            continue
        for line, word in _compared_literals(ast.parse(f.read_text(encoding="utf-8"))):
            if word in WORDS:
                found.append(f"{f.relative_to(SRC)}:{line}: {word!r}")
    assert not found, "\n".join(found)


def test_the_literal_finder_finds_a_retyped_status():
    """The check above can fail: it sees the forms the sources used."""
    code = 'a == "completed"\nb != "diverged"\nc in ("non_finite", "tilt_limit")\n'
    words = [w for _, w in _compared_literals(ast.parse(code))]
    assert words == ["completed", "diverged", "non_finite", "tilt_limit"]


def test_statuses_written_by_sweeps_are_members():
    """The status a sweep records for a start it refuses is the enum's (it used to be
    a literal that only sweeps and certify knew)."""
    from quadblf.sweep.batch_runs import _refused

    assert Status(_refused("x")["status"]) is Status.REFUSED_START
    assert Status.REFUSED_START.value == "refused_start"  # the stored text is unchanged


# ---------------------------------------------------------------------------
# controller labels, colours and the paper's controllers: from the classes
# ---------------------------------------------------------------------------


def test_every_registered_controller_has_a_label_and_its_own_colour():
    from quadblf.control import registry

    names = registry.names()
    assert len(names) >= 6
    for n in names:
        assert registry.label(n), n
        assert registry.colour(n), n
    colours = [registry.colour(n) for n in names]
    assert len(set(colours)) == len(colours), colours


def test_paper_controllers_are_those_whose_law_cites_a_paper_section():
    """The paper's controllers (the paper study's, a sweep's default) in section order,
    checked against the section each class's ``reference`` text cites."""
    import re

    from quadblf.control import registry
    from quadblf.experiments.paper import CONTROLLER_ORDER
    from quadblf.sweep.spec import parse_sweep

    cited = {}
    for n in registry.names():
        m = re.match(r"paper section (\d+)", registry.get(n).reference)
        if m:
            cited[n] = int(m.group(1))
    assert cited == {"backstepping": 4, "adaptive": 5, "blf": 6}
    order = tuple(sorted(cited, key=cited.__getitem__))
    assert registry.paper_controllers() == order
    assert CONTROLLER_ORDER == order
    spec = parse_sweep({"sweep": {"runs": 1}})
    assert tuple(e.name for e in spec.controllers) == order


@pytest.fixture(scope="module")
def short_run():
    from quadblf import Backstepping, SimSettings, simulate

    return simulate(Backstepping(), settings=SimSettings(duration=0.05))


def _legend(fig) -> dict[str, str]:
    """Legend text -> the colour of its line, as drawn."""
    from matplotlib.colors import to_hex

    leg = fig.axes[0].get_legend()
    return {
        t.get_text(): to_hex(h.get_color())
        for t, h in zip(leg.get_texts(), leg.legend_handles, strict=True)
    }


def test_figures_and_the_report_name_and_colour_controllers_as_their_classes_say(
    short_run, monkeypatch
):
    """Change a class's label and colour: the legend and the report follow (a copy
    kept in plots or report would not)."""
    from matplotlib.colors import to_hex

    from quadblf.control import BLF, registry
    from quadblf.experiments import report
    from quadblf.plots import plot_compare_errors

    names = registry.names()
    drawn = _legend(plot_compare_errors(dict.fromkeys(names, short_run)))
    assert drawn == {(registry.get(n).label or n): to_hex(registry.get(n).colour) for n in names}
    assert drawn["BLF"] == to_hex("tab:green")  # the paper figures' colour, kept

    monkeypatch.setattr(BLF, "label", "Barrier Lyapunov")
    monkeypatch.setattr(BLF, "colour", "tab:cyan")
    drawn = _legend(plot_compare_errors({"blf": short_run, "my run": short_run}))
    assert drawn["Barrier Lyapunov"] == to_hex("tab:cyan")
    assert "my run" in drawn  # a name no controller has is shown as it is
    assert report._label("blf") == "Barrier Lyapunov"
    assert report._label("blf (mambo)") == "blf (mambo)"


# ---------------------------------------------------------------------------
# one name for the preset: configs, sweeps, certify and tune
# ---------------------------------------------------------------------------


def test_sweeps_and_tune_choose_a_preset_by_the_name_configs_use():
    import tomllib

    from quadblf.config import build_config
    from quadblf.control import BLF
    from quadblf.errors import ConfigError
    from quadblf.sweep.spec import parse_sweep
    from tests.test_tune import small

    paper = BLF.presets["paper"]
    assert paper != BLF.presets[BLF.default_preset]  # the choice is visible
    cfg = build_config(tomllib.loads('[controller]\ntype = "blf"\n[gains]\npreset = "paper"\n'))
    assert cfg.controller.gains == paper
    for key in ("preset", "gain_set"):  # gain_set: the old spelling, still read
        spec = parse_sweep(tomllib.loads(f'[[controllers]]\ntype = "blf"\n{key} = "paper"\n'))
        assert spec.controllers[0].controller.gains == paper, key
    with pytest.raises(ConfigError, match=r"controllers\[0\]\.preset"):
        parse_sweep(tomllib.loads('[[controllers]]\ntype = "blf"\npreset = "fast"\n'))
    with pytest.raises(ConfigError, match=r"controllers\[0\]\.gain_set"):
        parse_sweep(
            tomllib.loads('[[controllers]]\ntype = "blf"\npreset = "paper"\ngain_set = "paper"\n')
        )

    from quadblf.tune import parse_tune

    for key in ("preset", "start"):  # start: the old spelling, still read
        data = small()
        data["controllers"]["blf"].pop("start")
        data["controllers"]["blf"][key] = "paper"
        search = parse_tune(data).search("blf")
        assert search.start_preset == "paper" and search.base.gains == paper, key
    data = small()
    data["controllers"]["blf"]["preset"] = "paper"  # beside start = "mambo"
    with pytest.raises(ConfigError, match=r"controllers\.blf\.start"):
        parse_tune(data)
