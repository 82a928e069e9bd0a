"""A compiled kernel is compiled once for all its compiled callers, not once more for a
caller that passes a constant. numba types a constant int or bool argument of a call between
compiled functions as a literal (``Literal[int](0)``) and compiles, and caches, a copy of
the callee for it. The same happens during type inference for an accumulator that starts at
a constant and is passed back in (``count = 0``; ``count = scan(..., count)``). So the
one-thread wrapper of a range kernel that passed ``0`` as the start of its range compiled
the kernel a second time beside the threaded blocks, which pass an int64: seconds for each
pair-list scan, paid in every fresh install. Such calls pass ``np.int64(0)``.

The check reads the engine's source: every call, inside an ``@njit`` function, of another
``@njit`` function of the engine, with any argument that is an int or bool constant, or a
variable that the caller assigns a constant anywhere. A call whose line, or the line above
it, says "on purpose" is a specialisation kept deliberately (its comment says why)."""

import ast
from pathlib import Path

import foamlab.engine

ENGINE = Path(foamlab.engine.__file__).parent


def _is_jit(fn: ast.FunctionDef) -> bool:
    for d in fn.decorator_list:
        n = d.func if isinstance(d, ast.Call) else d
        if (n.attr if isinstance(n, ast.Attribute) else getattr(n, "id", "")) in ("njit", "jit"):
            return True
    return False


def _literal(node) -> bool:
    return isinstance(node, ast.Constant) and type(node.value) in (int, bool)


def literal_calls(root: Path) -> list[str]:
    sources = {p: p.read_text() for p in sorted(root.rglob("*.py"))}
    trees = {p: ast.parse(src) for p, src in sources.items()}
    jitted = {fn.name for t in trees.values() for fn in ast.walk(t)
              if isinstance(fn, ast.FunctionDef) and _is_jit(fn)}
    found = []
    for path, tree in trees.items():
        for fn in ast.walk(tree):
            if not (isinstance(fn, ast.FunctionDef) and _is_jit(fn)):
                continue
            consts = {a.targets[0].id for a in ast.walk(fn)
                      if isinstance(a, ast.Assign) and len(a.targets) == 1
                      and isinstance(a.targets[0], ast.Name) and _literal(a.value)}
            for call in ast.walk(fn):
                if not isinstance(call, ast.Call):
                    continue
                f = call.func
                name = f.id if isinstance(f, ast.Name) else getattr(f, "attr", None)
                if name not in jitted:
                    continue
                lines = sources[path].splitlines()[call.lineno - 2:call.lineno]
                if any("on purpose" in ln for ln in lines):  # a copy of its own, said so
                    continue
                for arg in [*call.args, *(k.value for k in call.keywords)]:
                    if _literal(arg) or (isinstance(arg, ast.Name) and arg.id in consts):
                        found.append(f"{path.relative_to(root)}:{call.lineno} {fn.name} -> "
                                     f"{name}({ast.unparse(arg)})")
    return found


def test_no_compiled_call_passes_a_literal():
    assert literal_calls(ENGINE) == []


def test_the_check_finds_a_literal_argument_and_a_literal_accumulator(tmp_path):
    (tmp_path / "k.py").write_text(
        "from numba import njit\n"
        "@njit(cache=True)\n"
        "def scan(i, count, lo):\n"
        "    return count + i + lo\n"
        "@njit\n"
        "def build(n):\n"
        "    count = 0\n"
        "    for i in range(n):\n"
        "        count = scan(i, count, 0)\n"
        "    return count\n"
        "@njit\n"
        "def kept(n):\n"
        "    # compiled for the literal on purpose\n"
        "    return scan(n, n, 0)\n"
        "def python_caller(n):\n"
        "    return scan(n, 0, 0)\n")  # a call from Python is typed by value, not literal
    assert literal_calls(tmp_path) == ["k.py:9 build -> scan(count)", "k.py:9 build -> scan(0)"]
