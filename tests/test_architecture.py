"""The package structure as docs/architecture.md draws it: import contracts (import-linter) and
no hidden dependencies (function-local imports of the project's own modules)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("isac_sim", "vo", "fusion")


def test_import_contracts_hold():
    """Layers (cli -> sweep / commands -> pipeline -> stages -> libraries -> leaf), vo and fusion
    independent of the rest of isac_sim, no cycles: the contracts in pyproject.toml."""
    p = subprocess.run([sys.executable, "-c", "from importlinter.cli import lint_imports_command;"
                        "lint_imports_command()", "--no-cache"], cwd=ROOT, capture_output=True,
                       text=True)
    assert p.returncode == 0, p.stdout[-4000:] + p.stderr[-2000:]
    assert "0 broken" in p.stdout, p.stdout


def _local_project_imports(path: Path, root: Path = ROOT) -> list[str]:
    """Return ``file:line`` (relative to ``root``) of imports of the project's modules inside a
    function body that carry no ``deferred: <dependency>`` comment, on their line or in a
    comment line just above."""
    src = path.read_text()
    lines = src.splitlines()
    tree = ast.parse(src)
    bad = []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""] if node.level == 0 else ["."]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            own = any(n == "." or n.split(".")[0] in PACKAGES for n in names)
            above = lines[node.lineno - 2].strip() if node.lineno > 1 else ""
            said = "deferred:" in lines[node.lineno - 1] or \
                (above.startswith("#") and "deferred:" in above)
            if own and not said:
                bad.append(f"{path.relative_to(root)}:{node.lineno}")
    return bad


def test_no_hidden_function_local_imports_of_the_project():
    bad = []
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            bad += _local_project_imports(f)
    assert not bad, "function-local imports of the project (move them up, or say which heavy " \
                    "dependency they defer with '# deferred: <dep>'):\n" + "\n".join(bad)


def test_the_checker_finds_a_hidden_import(tmp_path):
    """The scan above can fail: a function-local project import without the comment is found."""
    # written outside the source tree: a lint or test run beside this one never sees it
    f = tmp_path / "isac_sim" / "_probe_for_test.py"
    f.parent.mkdir()
    f.write_text("def f():\n    from .scenario import load_scenario\n    return load_scenario\n"
                 "def g():\n    from .pipeline import run_scenario  # deferred: Sionna\n"
                 "def h():\n    import numpy\n    from vo.api import estimate\n")
    assert _local_project_imports(f, root=tmp_path) == ["isac_sim/_probe_for_test.py:2",
                                                        "isac_sim/_probe_for_test.py:8"]
