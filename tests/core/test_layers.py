"""The package's layers follow the data flow (the import-linter contract in pyproject.toml holds), and its modules
and functions stay small enough to read."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_no_module_imports_a_layer_above_its_own():
    pytest.importorskip("importlinter")
    # in a subprocess: import-linter reconfigures logging, which would disable the loggers of later tests
    code = ("import sys; from importlinter.cli import lint_imports; "
            f"sys.exit(lint_imports(config_filename={str(ROOT / 'pyproject.toml')!r}, no_cache=True, no_logo=True))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]


MAX_FILE_LINES, MAX_FUNCTION_LINES = 399, 60  # the README's "What is in the box": one job per module, a function fits a screen


def test_every_module_and_function_stays_readable_in_size():
    import ast

    too_long = []
    for path in sorted((ROOT / "src" / "pursuit").rglob("*.py")):
        text = path.read_text()
        name = path.relative_to(ROOT / "src")
        if text.count("\n") > MAX_FILE_LINES:  # every module under 400 lines
            too_long.append(f"{name}: {text.count(chr(10))} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:  # no function over 60
                    too_long.append(f"{name}: {node.name} is {length} lines")
    assert not too_long, "\n".join(too_long)
