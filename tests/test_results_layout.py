"""The results layer's layout: one topic per module, none over ~400 lines, data flowing one way, no import circles,
and the old entry points (fpirhc.analysis, fpirhc.paper, fpirhc.results.analysis) offering the same names."""
from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "fpirhc"
RESULTS = sorted((PKG / "results").glob("*.py"))
MAX_LINES = 400


def _imports(path: Path) -> set[str]:
    """The fpirhc modules ``path`` imports (absolute names), relative imports resolved."""
    pkg = "fpirhc." + ".".join(path.relative_to(PKG).with_suffix("").parts[:-1])
    pkg = pkg.rstrip(".")
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("fpirhc"):
                out.add(mod)
                out.update(f"{mod}.{a.name}" for a in node.names)  # `from . import analysis`
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("fpirhc"))
    return out


def test_results_modules_are_small():
    sizes = {p.name: len(p.read_text().splitlines()) for p in RESULTS}
    assert len(sizes) >= 6, sizes
    assert all(n <= MAX_LINES for n in sizes.values()), sizes


def test_runs_and_method_never_import_results():
    for layer in ("runs", "method"):
        for p in (PKG / layer).glob("*.py"):
            bad = [m for m in _imports(p) if m.startswith("fpirhc.results") or m in ("fpirhc.analysis", "fpirhc.paper")]
            assert not bad, (p.name, bad)


def test_results_imports_have_no_cycle():
    mods = {f"fpirhc.results.{p.stem}": p for p in RESULTS if p.stem != "__init__"}
    graph = {m: {d for d in _imports(p) if d in mods and d != m} for m, p in mods.items()}
    state: dict = {}

    def visit(m, stack):
        state[m] = "open"
        for d in graph[m]:
            assert state.get(d) != "open", "import cycle: " + " -> ".join([*stack, m, d])
            if d not in state:
                visit(d, [*stack, m])
        state[m] = "done"

    for m in graph:
        if m not in state:
            visit(m, [])
    # the facade gathers the topic modules; none of them goes back through it
    assert all("fpirhc.results.analysis" not in deps for m, deps in graph.items() if m != "fpirhc.results.analysis")


@pytest.mark.parametrize("facade, home", [("fpirhc.analysis", "fpirhc.results.analysis"),
                                          ("fpirhc.paper", "fpirhc.results.paper")])
def test_entry_modules_re_export_every_public_name(facade, home):
    f, h = importlib.import_module(facade), importlib.import_module(home)
    assert list(f.__all__) == list(h.__all__)
    for name in h.__all__:
        assert getattr(f, name) is getattr(h, name), name
    assert callable(f.main)


def test_facade_names_come_from_their_topic_modules():
    from fpirhc.results import analysis, claims, figures, load, summary

    for mod in (load, summary, claims, figures):
        for name in mod.__all__:
            if name in analysis.__all__:
                assert getattr(analysis, name) is getattr(mod, name), (mod.__name__, name)
    # every name the 834-line module offered is still offered
    old = ["Frames", "load", "from_results", "runs_row", "tidy_steps", "config_columns", "summary_table",
           "format_markdown", "select_run", "run_config", "evaluate_claims", "claims_markdown", "CLAIM_SCENARIOS",
           "DEFAULT_METRICS", "FIGURES", "plot_figure", "plot_fig2", "plot_fig3", "plot_fig4", "plot_fig5",
           "plot_fig6", "plot_fig7", "plot_fig8", "plot_fig9", "plot_fig10", "main", "DELAY_MIN_S",
           "HORIZON_DELAY_REL", "HORIZON_RMS_REL", "EXTRA_RUNS"]
    assert set(old) <= set(analysis.__all__)
