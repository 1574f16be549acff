"""``_core.pyi`` says what the compiled module binds: the same functions, parameters and defaults.

pybind11 writes each function's signature as the first line of its docstring;
the stub is parsed with ``ast``. A function bound without a stub, a stub
without a binding, or a renamed or reordered parameter fails here.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

from sneroadseg import _core

STUB = Path(__file__).resolve().parents[1] / "python" / "sneroadseg" / "_core.pyi"


def stub_signatures(text: str) -> dict[str, list[tuple[str, str | None]]]:
    """name -> [(parameter, default as source text or None)] of every function in a stub."""
    out = {}
    for node in ast.parse(text).body:
        if isinstance(node, ast.FunctionDef):
            args = node.args.args
            defaults = [None] * (len(args) - len(node.args.defaults)) + [ast.unparse(d) for d in node.args.defaults]
            out[node.name] = [(a.arg, d) for a, d in zip(args, defaults)]
            if node.args.kwonlyargs:  # keyword-only parameters follow a bare "*", as pybind11 writes them
                out[node.name] += [("*", None)] + [(a.arg, None if d is None else ast.unparse(d))
                                                   for a, d in zip(node.args.kwonlyargs, node.args.kw_defaults)]
    return out


def bound_signature(fn) -> list[tuple[str, str | None]]:
    """[(parameter, default or None)] from pybind11's signature line ``name(a: T, b: T = 1) -> R``."""
    line = (fn.__doc__ or "").splitlines()[0]
    inside = line[line.index("(") + 1: line.rindex(") ->")]
    params, depth, cur = [], 0, ""
    for ch in inside + ",":  # split on top-level commas (types may hold brackets)
        if ch == "," and depth == 0:
            if cur.strip():
                params.append(cur.strip())
            cur = ""
            continue
        depth += ch in "[(" and 1 or 0
        depth -= ch in "])" and 1 or 0
        cur += ch
    out = []
    for p in params:
        if p == "*":
            out.append(("*", None))
            continue
        name = re.match(r"\w+", p).group(0)
        default = p.split(" = ", 1)[1] if " = " in p else None
        out.append((name, default))
    return out


def _same_default(stub: str | None, bound: str | None) -> bool:
    """Equal literals; a stub's ``...`` stands for a default it does not spell out (e.g. inf)."""
    if stub == "..." and bound is not None:
        return True
    if stub is None or bound is None:
        return stub == bound
    try:
        return ast.literal_eval(stub) == ast.literal_eval(bound)
    except ValueError:
        return stub == bound


def test_stub_lists_every_bound_function_and_nothing_else():
    bound = {n for n in dir(_core) if not n.startswith("_") and callable(getattr(_core, n))}
    assert set(stub_signatures(STUB.read_text())) == bound


def test_stub_parameters_and_defaults_match_the_bindings():
    problems = []
    for name, stub in stub_signatures(STUB.read_text()).items():
        bound = bound_signature(getattr(_core, name))
        if [p for p, _ in stub] != [p for p, _ in bound]:
            problems.append(f"{name}: stub {[p for p, _ in stub]} vs bound {[p for p, _ in bound]}")
        elif not all(_same_default(s, b) for (_, s), (_, b) in zip(stub, bound)):
            problems.append(f"{name}: defaults {[d for _, d in stub]} vs {[d for _, d in bound]}")
    assert not problems, problems


def test_the_comparison_sees_a_difference():
    fake = "def f(a: int, b: int = 2) -> int: ...\n"
    assert stub_signatures(fake) == {"f": [("a", None), ("b", "2")]}
    assert not _same_default("2", "3") and _same_default("'x'", "'x'") and _same_default("None", "None")
    assert _same_default("...", "inf") and not _same_default("...", None)
