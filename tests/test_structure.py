"""The package's layering, checked: no import cycles, and production code never imports a reference.

Imports are read from the source (``ast``), top-level and function-local
alike, so a cycle hidden behind a local import counts too. Only imports
inside the package are followed.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "python" / "sneroadseg"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """The package modules ``path`` imports: ``from .x import y`` is ``x.y`` where y is a module, else ``x``."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("sneroadseg")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("sneroadseg"):
                out |= {f"{target}.{a.name}" if f"{target}.{a.name}" in modules else target for a in node.names}
    return out & modules


def import_graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    names = set(files) | {"sneroadseg._core"}  # the compiled module (its stub is _core.pyi)
    return {name: _imports(p, names) - {name} for name, p in files.items()}


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every cycle met by a depth-first search (each as the path that closes it)."""
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    return cycles


def test_no_import_cycles_inside_the_package():
    cycles = find_cycles(import_graph())
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_the_cycle_search_finds_cycles():
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b", "c"}, "b": {"c"}, "c": set()}) == []
    graph = import_graph()
    assert "sneroadseg.kitti.bev" in graph["sneroadseg.kitti"]      # the re-export is seen
    assert "sneroadseg.calib" in graph["sneroadseg.kitti.bev"]


def test_production_code_never_imports_a_reference():
    """The NumPy references are for tests and benchmarks; production modules must not lean on them."""
    bad = []
    modules = set(import_graph())
    for path in PACKAGE.rglob("*.py"):
        name = _module_name(path)
        if name.endswith(".reference"):
            continue
        bad += [f"{name} imports {m}" for m in _imports(path, modules)
                if m.split(".")[-1] == "reference"]
    assert not bad, bad


def test_the_math_knows_nothing_of_python():
    """C++ math files include no pybind11 or Python header (the build enforces it too)."""
    cpp = PACKAGE.parents[1] / "cpp"
    bad = [p.name for p in cpp.glob("*.[ch]pp")
           if not p.name.startswith("bind") and p.name != "module.cpp"
           and any(h in p.read_text() for h in ("pybind11", "Python.h"))]
    assert not bad, bad


def test_the_library_never_imports_the_workflows():
    """calib, io, normals, kitti, depth, synth and model stand without the application layer."""
    graph = import_graph()
    app = ("sneroadseg.workflows", "sneroadseg.cli")
    library = [m for m in graph if not m.startswith(app) and m not in ("sneroadseg", "sneroadseg.__main__")]
    bad = [f"{m} imports {t}" for m in library for t in graph[m] if t.startswith(app)]
    assert not bad, bad



def private_imports() -> list[str]:
    """Every ``from M import _name`` in the package where ``_name`` is M's private name.

    A name that starts with one underscore belongs to its module: no other module
    imports it. Modules named ``_something.py`` (``_checks``, ``_lock``, ``_inputs``,
    ``cli/_args``, ...) are how the package shares helpers: importing such a module,
    or a public name from it, is fine (``from .. import _core``, ``from ._inputs import
    as_depth``); only underscore names are refused, from any module. Dunder names
    (``__version__``) are public.
    """
    modules = set(import_graph())
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        name = _module_name(path)
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, ast.ImportFrom):
                continue
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            if not source.startswith("sneroadseg"):
                continue
            for alias in node.names:
                private = alias.name.startswith("_") and not alias.name.startswith("__")
                is_module = f"{source}.{alias.name}" in modules | {"sneroadseg._core"}
                if private and not is_module:
                    bad.append(f"{name} imports {alias.name} from {source}")
    return bad


def test_no_module_imports_another_modules_private_names():
    bad = private_imports()
    assert not bad, bad


def test_the_private_import_check_sees_one(tmp_path, monkeypatch):
    (tmp_path / "sneroadseg").mkdir()
    (tmp_path / "sneroadseg" / "__init__.py").write_text("")
    (tmp_path / "sneroadseg" / "a.py").write_text("def _helper(): pass\n")
    (tmp_path / "sneroadseg" / "_shared.py").write_text("def helper(): pass\n")
    (tmp_path / "sneroadseg" / "b.py").write_text("from .a import _helper\nfrom . import _shared\n"
                                                  "from ._shared import helper\n")
    monkeypatch.setitem(globals(), "PACKAGE", tmp_path / "sneroadseg")
    assert private_imports() == ["sneroadseg.b imports _helper from sneroadseg.a"]


CPP = PACKAGE.parents[1] / "cpp"
MAX_CPP_FILE_LINES = 900
MAX_CPP_FUNCTION_LINES = 100


def _cpp_code_lines(text: str) -> list[str]:
    """The lines of C++ source with comments and string and character literals blanked and
    preprocessor lines (with their continuations) emptied: braces left are the code's."""
    out, i, n = [], 0, len(text)
    while i < n:
        if text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text.startswith("/*", i):
            j = text.find("*/", i + 2)
            j = n if j < 0 else j + 2
            out.append(re.sub(r"[^\n]", " ", text[i:j]))
            i = j
        elif text[i] in "\"'":
            j = i + 1
            while j < n and text[j] != text[i]:
                j += 2 if text[j] == "\\" else 1
            out.append(" " * (min(j, n - 1) + 1 - i))
            i = j + 1
        else:
            out.append(text[i])
            i += 1
    lines = "".join(out).split("\n")
    continued = False
    for k, line in enumerate(lines):
        if continued or line.lstrip().startswith("#"):
            continued = line.rstrip().endswith("\\")
            lines[k] = ""
    return lines


def cpp_functions(text: str) -> list[tuple[str, int, int]]:
    """(name, first line, length in lines) of each function defined at namespace or class scope.

    A function is a ``{`` at that scope whose head (the code since the last ``;``, ``{`` or
    ``}``) holds a parameter list and is no namespace, class or initialiser; it runs from the
    head's first line (``template`` included) to the matching ``}``. Lambdas and local classes
    count in the function that holds them.
    """
    found: list[tuple[str, int, int]] = []
    stack: list[tuple[str, int, str]] = []  # (kind, head's first line, head) per open brace
    head, head_line = "", 0
    for number, line in enumerate(_cpp_code_lines(text), 1):
        for ch in line + "\n":
            if ch == "{":
                kind = "block"
                h = re.sub(r"__attribute__\s*\(\(.*?\)\)", " ", " ".join(head.split()))
                if all(k == "scope" for k, _, _ in stack):
                    before_args = re.sub(r"\boperator\s*[^\s(]+", "operator", h.split("(")[0])
                    if re.match(r"(inline\s+)?namespace\b|extern\b", h) or re.search(r"\b(struct|class|union)\b[^()]*$", h):
                        kind = "scope"
                    elif "(" in h and "=" not in before_args:
                        kind = "function"
                stack.append((kind, head_line, h))
                head = ""
            elif ch == "}":
                assert stack, f"unbalanced }} at line {number}"
                kind, start, h = stack.pop()
                if kind == "function":
                    name = re.findall(r"(operator\s*[^\s(]+|[~\w:]+)\s*\(", h)
                    found.append((name[0] if name else h, start, number - start + 1))
                head = ""
            elif ch == ";":
                head = ""
            else:
                if not head.strip() and not ch.isspace():
                    head_line = number
                head += ch
    assert not stack, f"unbalanced {{ (opened at line {stack[-1][1]})"
    return found


def test_the_cpp_function_scan_measures_functions():
    source = """namespace a {
namespace {
// int g() { in a comment
int f(int x) {
  auto g = [&](int y) {
    return "}"[0] + y;
  };
  return g(x);
}
}  // namespace
struct S {
  int m() const { return 1; }
  int k[2] = {1, 2};
  bool operator==(const S& o) const { return k[0] == o.k[0]; }
};
constexpr int t[] = {1, 2};
#define M(x) \\
  { x }
template <class T>
__attribute__((target("avx2"))) T h(T v)
{
  return v;
}
}  // namespace a
"""
    assert cpp_functions(source) == [("f", 4, 6), ("m", 12, 1), ("operator==", 14, 1), ("h", 19, 5)]


def test_no_cpp_file_over_900_lines_and_no_cpp_function_over_100_lines():
    """Every C++ source (cpp/*.cpp, *.hpp, *.inc) stays readable: files of at most 900 lines,
    functions (lambdas counted in the function that holds them) of at most 100."""
    files = sorted(p for ext in ("cpp", "hpp", "inc") for p in CPP.glob(f"*.{ext}"))
    functions = {p: cpp_functions(p.read_text()) for p in files}
    names = {name for found in functions.values() for name, _, _ in found}
    assert {"inverse_depth_fit", "densify", "share_jobs", "bind_kitti"} <= names  # the scan sees them
    long_files = [f"{p.name}: {n} lines" for p in files
                  if (n := len(p.read_text().splitlines())) > MAX_CPP_FILE_LINES]
    long_functions = [f"{p.name}:{line} {name}: {n} lines" for p, found in functions.items()
                      for name, line, n in found if n > MAX_CPP_FUNCTION_LINES]
    assert not long_files and not long_functions, long_files + long_functions


MAX_PYTHON_FUNCTION_LINES = 100


def python_functions(path: Path) -> list[tuple[str, int, int]]:
    """``(name, first line, lines)`` of every function and method in ``path``, nested ones too
    (a nested function also counts in the one that holds it); decorators are not counted."""
    tree = ast.parse(path.read_text(), filename=str(path))
    return [(node.name, node.lineno, node.end_lineno - node.lineno + 1) for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno is not None]


def test_no_python_function_over_100_lines():
    """Every function in python/sneroadseg stays readable: at most 100 lines, def to last line."""
    found = {p: python_functions(p) for p in sorted(PACKAGE.rglob("*.py"))}
    assert {"_train", "_sample_objects", "main"} <= {name for f in found.values() for name, _, _ in f}
    long_functions = [f"{p.relative_to(PACKAGE)}:{line} {name}: {n} lines" for p, f in found.items()
                      for name, line, n in f if n > MAX_PYTHON_FUNCTION_LINES]
    assert not long_functions, long_functions
