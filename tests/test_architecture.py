"""The library's shape (issue 14): functions of one job (at most 120 body lines), no private names imported
across modules, no module-level import cycles."""

from __future__ import annotations

import ast

from conftest import REPO

MAX_BODY_LINES = 120


def _modules():
    for path in sorted((REPO / "vict").rglob("*.py")):
        name = ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
        yield name, path, ast.parse(path.read_text(encoding="utf-8"))


def _body_lines(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    body = fn.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
            and isinstance(body[0].value.value, str):
        body = body[1:]  # the docstring does not count
    return body[-1].end_lineno - body[0].lineno + 1 if body else 0


def test_no_library_function_is_longer_than_120_body_lines():
    long = [f"{path.relative_to(REPO)}:{node.name} ({_body_lines(node)})"
            for _, path, tree in _modules() for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and _body_lines(node) > MAX_BODY_LINES]
    assert not long, "split these into parts with one job each: " + ", ".join(long)


def test_the_counter_counts_body_lines():
    fn = ast.parse('def f():\n    """doc\n    string"""\n    a = 1\n\n    return a\n').body[0]
    assert _body_lines(fn) == 3


def test_no_private_name_is_imported_from_another_module():
    found = []
    for name, path, tree in _modules():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("vict") \
                    and node.module != name:
                found += [f"{path.relative_to(REPO)}: {a.name} from {node.module}" for a in node.names
                          if a.name.startswith("_") and not a.name.startswith("__")]
    assert not found, "make these public or move them: " + "; ".join(found)


def test_no_import_cycle_between_library_modules():
    deps = {}
    for name, _, tree in _modules():
        deps[name] = {n.module for n in tree.body if isinstance(n, ast.ImportFrom) and n.module
                      and n.module.startswith("vict") and n.module != name}
    seen, stack, cycles = set(), [], []

    def visit(m):
        if m in stack:
            cycles.append(" -> ".join([*stack[stack.index(m):], m]))
            return
        if m in seen:
            return
        seen.add(m)
        stack.append(m)
        for d in sorted(deps.get(m, ())):
            visit(d)
        stack.pop()

    for m in sorted(deps):
        visit(m)
    assert not cycles, cycles


def test_lint_and_format_are_pinned():
    pins = (REPO / "requirements-test.txt").read_text()
    assert all(f"{tool}==" in pins for tool in ("ruff", "snakefmt", "black"))
    assert "make lint" in (REPO / ".ci/run").read_text()
