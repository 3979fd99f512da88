"""No function in src/ is longer than 80 lines (a function reads in one screen), except numba kernels,
whose docstrings say why they are longer."""
from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
MAX_LINES = 80

def _is_numba_kernel(fn: ast.FunctionDef) -> bool:
    for d in fn.decorator_list:
        target = d.func if isinstance(d, ast.Call) else d
        name = target.attr if isinstance(target, ast.Attribute) else getattr(target, "id", "")
        if name in ("njit", "jit", "vectorize", "guvectorize", "stencil"):
            return True
    return False


def long_functions(src: Path = SRC, limit: int = MAX_LINES) -> dict[str, int]:
    """{"path:qualname": lines} of every function longer than ``limit`` lines (numba kernels excluded)."""
    out = {}
    for path in sorted(src.rglob("*.py")):
        rel = path.relative_to(src).as_posix()

        def visit(node, prefix=""):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    name = f"{prefix}{child.name}"
                    if not isinstance(child, ast.ClassDef):
                        n = child.end_lineno - child.lineno + 1
                        if n > limit and not _is_numba_kernel(child):
                            out[f"{rel}:{name}"] = n
                    visit(child, name + ".")

        visit(ast.parse(path.read_text()))
    return out


def test_no_function_over_80_lines():
    long = long_functions()
    assert not long, long


def test_long_numba_kernels_say_why():
    for path in sorted(SRC.rglob("*.py")):
        for fn in ast.walk(ast.parse(path.read_text())):
            if isinstance(fn, ast.FunctionDef) and _is_numba_kernel(fn) and fn.end_lineno - fn.lineno + 1 > MAX_LINES:
                doc = ast.get_docstring(fn) or ""
                assert "kernel" in doc.lower() or "numba" in doc.lower(), f"{path.name}:{fn.name} says not why it is long"


def test_the_checker_sees_a_long_function(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(85))
    (tmp_path / "m.py").write_text(f"def f():\n{body}\n\n\nclass C:\n    def g(self):\n        return 1\n"
                                   f"\n\n@numba.njit\ndef k():\n{body}\n")
    assert long_functions(tmp_path) == {"m.py:f": 86}
