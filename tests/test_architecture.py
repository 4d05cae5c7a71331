"""The layers import only downward: app -> experiments -> policy -> data -> sim (docs/architecture.md)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LAYERS = ("sim", "data", "policy", "experiments", "app")  # each may import only the ones before it


def project_imports(path: Path) -> set[str]:
    """Top-level project packages a module imports, at module level or inside functions."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
            [node.module] if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 else []
        found |= {n.split(".")[0] for n in names if n.split(".")[0] in LAYERS}
    return found


@pytest.mark.parametrize("layer", LAYERS)
def test_a_layer_imports_only_the_layers_below_it(layer):
    allowed = set(LAYERS[: LAYERS.index(layer) + 1])
    bad = {str(p.relative_to(ROOT)): sorted(project_imports(p) - allowed) for p in (ROOT / layer).rglob("*.py")}
    assert not {k: v for k, v in bad.items() if v}, f"{layer} may import only {sorted(allowed)}"


def test_the_check_sees_an_upward_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from app.cli import main\n    import policy.flow\n")
    assert project_imports(f) == {"app", "policy"}


MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 60
GENERATED = {("sim/model.py", "model_xml")}  # the MJCF text: one template, read top to bottom


def test_modules_and_functions_stay_readable_in_one_sitting():
    long_modules, long_functions = [], []
    for layer in LAYERS:
        for p in (ROOT / layer).rglob("*.py"):
            rel = str(p.relative_to(ROOT))
            text = p.read_text()
            if text.count("\n") > MAX_MODULE_LINES:
                long_modules.append(rel)
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and (rel, node.name) not in GENERATED:
                    if node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES:
                        long_functions.append(f"{rel}:{node.lineno} {node.name}")
    assert not long_modules, f"modules over {MAX_MODULE_LINES} lines: {long_modules}"
    assert not long_functions, f"functions over {MAX_FUNCTION_LINES} lines: {long_functions}"


def _modules_imported(path: Path) -> set[str]:
    """Every module a file imports, by its full dotted name (type-only imports included)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    return found


def test_the_tabs_use_the_small_tab_interface_not_the_whole_page():
    tabs = sorted((ROOT / "app").glob("ui_*.py"))
    assert {p.stem for p in tabs} >= {"ui_demos", "ui_policy", "ui_guide", "ui_replay"}
    for p in tabs:  # app.ui imports the tabs; a tab that imported app.ui would close a circle
        assert not {m for m in _modules_imported(p) if m == "app.ui" or m.startswith("app.ui.")}, p.name
        assert "app.tab.TabHost" in _modules_imported(p), p.name
