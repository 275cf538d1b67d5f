"""The repository's shape: no import circle, small modules, a thin main job, no copied code, and one
home for each constant the env, the datasets and the policies share.

These read the source only (``ast`` / ``tokenize``); nothing is imported or run.

Checked code: the packages ``lerobot_eam``, ``datasets_gen`` and ``lerobot_policy_eam``, and the
python files of ``benchmarks/`` and ``scripts/`` (run as scripts with their folder on ``sys.path``,
so a module there is named by its file stem). ``tests/`` is not checked.

Rules, as the tests below apply them:

- Import graph, one per package or script folder: every ``import`` / ``from ... import`` anywhere
  in a module (top level, inside functions, under ``if``) is an edge to the module of the same
  package or folder it names; relative imports are resolved against the importing module's
  package; ``from pkg import name`` is an edge to ``pkg.name`` when that is a module, else to
  ``pkg``. Importing ``a.b.c`` runs ``a/__init__`` first, but that is not counted as an edge: a
  package importing its own submodules would otherwise always be a circle.
- Module size: a module's physical lines, ``len(source.splitlines())``: every line counts, blank
  lines, comments and docstrings included (what a reader scrolls through). At most
  ``MAX_MODULE_LINES`` (400) in every checked module, at most ``MAX_EXPERIMENT_MODULE_LINES`` (350)
  in ``lerobot_eam/experiments/``.
- Code lines: lines holding a token that is not a comment, excluding docstrings (the leading
  string of a module, class or function); blank lines never count.
- Repeated blocks: each module reduced to its code lines (as above, also without import
  statements), stripped of indentation; a block is 6 consecutive such lines, and no block may
  appear twice anywhere in ``lerobot_eam/`` (in one module or two).
- One home (:data:`HOMES`): a shared constant is assigned, by name, only in its home module, and
  its value is written as a literal (outside docstrings) nowhere else; everywhere else imports it.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from collections import defaultdict
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "lerobot_eam"
ROOT = REPO / PACKAGE
PACKAGES = ("lerobot_eam", "datasets_gen", "lerobot_policy_eam")
SCRIPT_FOLDERS = ("benchmarks", "scripts")
MAX_MODULE_LINES = 400
MAX_EXPERIMENT_MODULE_LINES = 350
MAX_MAIN_JOB_CODE_LINES = 80
BLOCK_LINES = 6


def _group_modules(group: str) -> dict[str, Path]:
    """Module name -> path of a package (dotted names from the repo root) or a script folder (file stems)."""
    if group in SCRIPT_FOLDERS:
        return {p.stem: p for p in sorted((REPO / group).glob("*.py"))}
    modules = {}
    for p in sorted((REPO / group).rglob("*.py")):
        parts = list(p.relative_to(REPO).with_suffix("").parts)
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return modules


GROUPS = {group: _group_modules(group) for group in PACKAGES + SCRIPT_FOLDERS}
MODULES = GROUPS[PACKAGE]
CHECKED_FILES = [path for modules in GROUPS.values() for path in modules.values()]


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of ``modules`` (``name``'s package or folder) it imports anywhere in its source
    (see the module docstring)."""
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
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:  # `import a.b.c` where c is a function / class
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


def _docstrings(tree: ast.AST) -> list[ast.Constant]:
    """The leading string of the module and of each class and function."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                found.append(first.value)
    return found


def _docstring_lines(tree: ast.AST) -> set[int]:
    return {n for doc in _docstrings(tree) for n in range(doc.lineno, doc.end_lineno + 1)}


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


def _graph(group: str) -> dict[str, set[str]]:
    modules = GROUPS[group]
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def test_the_import_graph_counts_lazy_and_relative_imports():
    # The circle test below is only as good as the graph it searches.
    graph = _graph(PACKAGE)
    assert "lerobot_eam.backbones" in graph["lerobot_eam.experiments.specs"]  # a function-level import
    assert "lerobot_eam.backbones.groups" in graph["lerobot_eam.backbones.unet"]  # `from .groups import ...`
    assert {"datasets_gen", "benchmarks", "scripts"} <= set(GROUPS) and all(GROUPS.values())


@pytest.mark.parametrize("group", list(GROUPS))
def test_no_package_or_script_folder_has_an_import_circle(group):
    cycle = _find_cycle(_graph(group))
    assert cycle is None, f"import circle in {group}: " + " -> ".join(cycle)


def test_the_cycle_finder_finds_a_known_circle():
    # The property above is only as good as its search.
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _find_cycle(graph) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("group", list(GROUPS))
def test_no_module_outside_tests_is_over_400_lines(group):
    sizes = {str(p.relative_to(REPO)): len(p.read_text().splitlines()) for p in GROUPS[group].values()}
    too_long = {name: n for name, n in sizes.items() if n > MAX_MODULE_LINES}
    assert not too_long, f"modules over {MAX_MODULE_LINES} lines (split them by concern): {too_long}"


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


# ---------------------------------------------------------------------------------------------
# one home per shared constant
# ---------------------------------------------------------------------------------------------
TCP_FIELDS = ("x", "y", "z", "yaw", "gripper")
IMAGE_SIZE_NAME = re.compile(r"image_size|size_px|height_px|width_px", re.IGNORECASE)


def _assigned_names(tree: ast.AST):
    """(name, line) of every name or attribute assigned a value (plain or annotated assignment)."""
    for node in ast.walk(tree):
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) and node.value else []
        for t in targets:
            if isinstance(t, ast.Name | ast.Attribute):
                yield (t.id if isinstance(t, ast.Name) else t.attr), node.lineno


def _named_values(tree: ast.AST):
    """(name, value node) of assignments, keyword arguments and parameter defaults."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign | ast.AnnAssign) and node.value is not None:
            for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                if isinstance(t, ast.Name | ast.Attribute):
                    yield (t.id if isinstance(t, ast.Name) else t.attr), node.value
        elif isinstance(node, ast.keyword) and node.arg:
            yield node.arg, node.value
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            a = node.args
            positional = a.posonlyargs + a.args
            yield from ((arg.arg, d) for arg, d in zip(positional[len(positional) - len(a.defaults):], a.defaults, strict=True))
            yield from ((arg.arg, d) for arg, d in zip(a.kwonlyargs, a.kw_defaults, strict=True) if d is not None)


def _constants(node: ast.AST) -> list:
    return [e.value if isinstance(e, ast.Constant) else None for e in node.elts] if isinstance(node, ast.Tuple | ast.List) else []


def _grasp_target_literals(tree, docstrings):
    return [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Constant) and n.value == "grasp_target" and n not in docstrings]


def _tcp_layout_literals(tree, docstrings):
    # The field names in order, or the vector's shape (5,) written out instead of derived from them.
    return [n.lineno for n in ast.walk(tree) if tuple(_constants(n)) == TCP_FIELDS or (isinstance(n, ast.Tuple) and _constants(n) == [5])]


def _gripper_opening_literals(tree, docstrings):
    return [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Constant) and n.value == 0.08]


def _image_size_literals(tree, docstrings):
    # 64 given to an image-size name, or written twice in one shape tuple (3, 64, 64).
    named = [v.lineno for name, v in _named_values(tree) if IMAGE_SIZE_NAME.search(name)
             and isinstance(v, ast.Constant) and v.value == 64]
    return named + [n.lineno for n in ast.walk(tree) if _constants(n).count(64) >= 2]


# What each shared constant is, its home, the names only the home assigns, and how its value looks
# written out (lines of a module's syntax tree).
HOMES = {
    "the grasp label key": ("lerobot_eam/envs/features.py", {"GRASP_TARGET_KEY"}, _grasp_target_literals),
    "the 5-D TCP action/state layout": ("lerobot_eam/envs/features.py", {"TCP_FIELDS", "TCP_DIM"},
                                        _tcp_layout_literals),
    "the gripper opening": ("lerobot_eam/envs/grasp_geometry.py", {"GRIPPER_OPENING_M"}, _gripper_opening_literals),
    "the finger width": ("lerobot_eam/envs/grasp_geometry.py", {"FINGER_WIDTH_M"}, None),
    "the default image size": ("lerobot_eam/workspace.py", {"IMAGE_SIZE_PX"}, _image_size_literals),
}


@pytest.mark.parametrize("what", list(HOMES))
def test_each_shared_constant_is_written_only_in_its_home(what):
    home, names, literals = HOMES[what]
    assert (REPO / home).is_file()
    misplaced = []
    for path in CHECKED_FILES:
        rel = str(path.relative_to(REPO))
        if rel == home:
            continue
        tree = ast.parse(path.read_text(), rel)
        misplaced += [f"{rel}:{line} assigns {name}" for name, line in _assigned_names(tree) if name in names]
        if literals is not None:
            misplaced += [f"{rel}:{line} writes its value" for line in literals(tree, set(_docstrings(tree)))]
    assert not misplaced, f"{what} has its home in {home}; import it from there instead:\n" + "\n".join(misplaced)


def test_the_one_home_checks_recognise_what_they_look_for():
    # The property above is only as good as its recognisers.
    tree = ast.parse('''
def f(image_size=64, key="grasp_target"):
    """Reads "grasp_target"."""
    names = ["x", "y", "z", "yaw", "gripper"]
    return dict(shape=(5,), size=(3, 64, 64), opening=0.08, height_px=64)
''')
    docstrings = set(_docstrings(tree))
    assert _grasp_target_literals(tree, docstrings) == [2]  # the default, not the docstring
    assert sorted(_tcp_layout_literals(tree, docstrings)) == [4, 5]
    assert _gripper_opening_literals(tree, docstrings) == [5]
    assert sorted(_image_size_literals(tree, docstrings)) == [2, 5, 5]
    assert [name for name, _ in _assigned_names(ast.parse("GRIPPER_OPENING_M = 0.08\nx: int = 1"))] == ["GRIPPER_OPENING_M", "x"]
