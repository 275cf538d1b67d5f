"""The package's shape: no import circle, small experiment modules, a thin main job, no copied code.

These read the source only (``ast`` / ``tokenize``); nothing is imported or run.

Rules, as the tests below apply them:

- Import graph: every ``import`` / ``from ... import`` anywhere in a module (top level, inside
  functions, under ``if``) is an edge to the ``lerobot_eam`` module it names; relative imports
  are resolved against the importing module's package; ``from pkg import name`` is an edge to
  ``pkg.name`` when that is a module, else to ``pkg``. Importing ``a.b.c`` runs ``a/__init__``
  first, but that is not counted as an edge: a package importing its own submodules would
  otherwise always be a circle.
- Code lines: lines holding a token that is not a comment, excluding docstrings (the leading
  string of a module, class or function); blank lines never count.
- Repeated blocks: each module reduced to its code lines (as above, also without import
  statements), stripped of indentation; a block is 6 consecutive such lines, and no block may
  appear twice anywhere in ``lerobot_eam/`` (in one module or two).
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from collections import defaultdict
from pathlib import Path

PACKAGE = "lerobot_eam"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE
MAX_EXPERIMENT_MODULE_LINES = 350
MAX_MAIN_JOB_CODE_LINES = 80
BLOCK_LINES = 6


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _imports(name: str, path: Path) -> set[str]:
    """The package modules ``name`` imports anywhere in its source (see the module docstring)."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                here = name.split(".") if is_package else name.split(".")[:-1]
                base = ".".join(here[: len(here) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in MODULES:  # `import a.b.c` where c is a function / class
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle as [m0, m1, ..., m0], or None (depth-first search, white/grey/black)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def _docstring_lines(tree: ast.AST) -> set[int]:
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                lines.update(range(first.lineno, first.end_lineno + 1))
    return lines


def _code_lines(path: Path, drop_imports: bool = False) -> list[tuple[int, str]]:
    """(line number, stripped text) of the code lines of ``path`` (see the module docstring)."""
    source = path.read_text()
    tree = ast.parse(source, str(path))
    skip = _docstring_lines(tree)
    if drop_imports:
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                skip.update(range(node.lineno, node.end_lineno + 1))
    ignored = {tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT,
               tokenize.ENCODING, tokenize.ENDMARKER}
    code = set()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type not in ignored:
            code.update(range(tok.start[0], tok.end[0] + 1))
    text = source.splitlines()
    return [(n, text[n - 1].strip()) for n in sorted(code - skip) if text[n - 1].strip()]


def test_the_package_has_no_import_circle_lazy_imports_included():
    graph = {name: _imports(name, path) for name, path in MODULES.items()}
    assert "lerobot_eam.backbones" in graph["lerobot_eam.experiments.specs"]  # a function-level import is an edge
    cycle = _find_cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def test_the_cycle_finder_finds_a_known_circle():
    # The property above is only as good as its search.
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _find_cycle(graph) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None


def test_every_experiments_module_is_at_most_350_lines():
    sizes = {p.name: len(p.read_text().splitlines()) for p in sorted((ROOT / "experiments").glob("*.py"))}
    too_long = {name: n for name, n in sizes.items() if n > MAX_EXPERIMENT_MODULE_LINES}
    assert not too_long, f"modules over {MAX_EXPERIMENT_MODULE_LINES} lines: {too_long}"


def test_the_main_job_is_a_thin_preset_that_builds_no_lerobot_command():
    path = ROOT / "pipeline.py"
    code = _code_lines(path)
    assert len(code) <= MAX_MAIN_JOB_CODE_LINES, f"{path.name}: {len(code)} code lines > {MAX_MAIN_JOB_CODE_LINES}"
    tree = ast.parse(path.read_text())
    flags = [c.value for c in ast.walk(tree) if isinstance(c, ast.Constant) and isinstance(c.value, str)
             and re.search(r"--(policy|env|dataset|eval|wandb)\.|--(output_dir|steps|batch_size|seed)=", c.value)]
    assert not flags, f"{path.name} builds LeRobot command lines itself ({flags}); lerobot_eam.lerobot_cli does"
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import | ast.ImportFrom) for a in n.names}
    assert not imported & {"subprocess", "lerobot_bin", "run_logged", "train_command", "eval_command"}


def test_no_block_of_six_code_lines_is_repeated_in_the_package():
    seen: dict[tuple[str, ...], list[str]] = defaultdict(list)
    for path in MODULES.values():
        lines = _code_lines(path, drop_imports=True)
        for i in range(len(lines) - BLOCK_LINES + 1):
            window = lines[i: i + BLOCK_LINES]
            seen[tuple(text for _, text in window)].append(f"{path.relative_to(ROOT.parent)}:{window[0][0]}")
    repeated = {block: places for block, places in seen.items() if len(places) > 1}
    report = "\n\n".join(" and ".join(places) + ":\n    " + "\n    ".join(block) for block, places in repeated.items())
    assert not repeated, f"{len(repeated)} repeated block(s) of {BLOCK_LINES} lines:\n{report}"
