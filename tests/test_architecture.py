"""The shape of the house: imports point down the layers, no cycles, a light ``mhr --help``.

The layers (docs/architecture.md), from the bottom:

1. errors, constants, files, outputs, cache, threads
2. model maths: rotations, kinematics, skinning, correctives, definition, blocks, rigpose (data)
3. the model and its evaluation: model, params, evaluate, retarget
4. formats (readers and writers): they may use layers 1-2's errors, files, constants,
   rotations and the RigPose data, never the model maths that evaluates
5. assets, sample, render, and the job toolkit (distributed: engines, guard, staging, model
   cache, journal, shards, reports, the one runner)
6. pipelines, each owning its jobs: export, fit, smpl, motion
7. the click CLI

Beyond the layers: the format registry is the one list of formats (no literal list of format
names or extensions elsewhere in the library), and every command-line option is defined once.

Every import statement counts, also inside functions: a function-level import of the project's
own modules is allowed only in the CLI (it keeps ``mhr --help`` from loading the library).
"""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = [
    ("mhr_cli.errors", "mhr_cli.constants", "mhr_cli.files", "mhr_cli.outputs", "mhr_cli.cache", "mhr_cli.threads",
     "mhr_cli.safeload"),
    ("mhr_cli.rotations", "mhr_cli.kinematics", "mhr_cli.skinning", "mhr_cli.correctives", "mhr_cli.definition",
     "mhr_cli.blocks", "mhr_cli.rigpose"),
    ("mhr_cli.model", "mhr_cli.params", "mhr_cli.evaluate", "mhr_cli.retarget"),
    ("mhr_cli.formats",),
    ("mhr_cli.assets", "mhr_cli.sample", "mhr_cli.render", "mhr_cli.distributed"),
    ("mhr_cli.export", "mhr_cli.fit", "mhr_cli.smpl", "mhr_cli.motion"),
    ("mhr_cli.cli",),
]
# What a format may use besides the formats package: errors, files, constants, rotation conventions
# and the data the core hands it. Everything else below layer 4 evaluates the model.
# the shared plumbing (errors, constants, files and outputs, safe loading), rotations and RigPose
FORMATS_MAY_USE = ("mhr_cli.errors", "mhr_cli.constants", "mhr_cli.files", "mhr_cli.outputs", "mhr_cli.safeload",
                   "mhr_cli.rotations", "mhr_cli.rigpose")


def module_name(path: Path, root: Path = ROOT) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[0] == "formats":  # installed as mhr_cli.formats (pyproject's package-dir)
        parts = ["mhr_cli"] + parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    files = list((ROOT / "mhr_cli").rglob("*.py")) + list((ROOT / "formats").rglob("*.py"))
    return {module_name(p): p for p in files}


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The project module an imported name refers to (a module, or the module defining a name)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def imports(path: Path, modules: dict[str, Path], root: Path = ROOT) -> list[tuple[str, int, bool]]:
    """(imported project module, line, inside a function) for every import statement of a file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    me = module_name(path, root)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    found: list[tuple[str, int, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                for a in child.names:
                    if a.name.startswith("mhr_cli"):
                        found.append((_resolve(a.name, modules), child.lineno, in_function))
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    base = ".".join(package.split(".")[: len(package.split(".")) - child.level + 1] + ([base] if base else []))
                if base.startswith("mhr_cli"):
                    for a in child.names:
                        target = _resolve(f"{base}.{a.name}", modules)
                        found.append((target, child.lineno, in_function))
            visit(child, inner)

    visit(tree, False)
    return [(t, line, fn) for t, line, fn in found if t and t != me]


def layer_of(module: str) -> int:
    for i, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return i + 1
    raise AssertionError(f"{module} is in no layer: add it to LAYERS (and docs/architecture.md)")


@pytest.fixture(scope="module")
def graph() -> dict[str, list[tuple[str, int, bool]]]:
    modules = project_modules()
    return {m: imports(p, modules) for m, p in modules.items()}


def test_every_module_has_a_layer(graph) -> None:  # noqa: ANN001
    for m in graph:
        if m != "mhr_cli":
            layer_of(m)


def upward_imports(graph: dict[str, list[tuple[str, int, bool]]]) -> list[str]:
    return [f"{m} (layer {layer_of(m)}) imports {t} (layer {layer_of(t)}) at line {line}"
            for m, edges in graph.items() if m != "mhr_cli" for t, line, _ in edges
            if t != "mhr_cli" and layer_of(t) > layer_of(m)]


def find_cycles(graph: dict[str, list[tuple[str, int, bool]]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    edges = {m: sorted({t for t, _, _ in e}) for m, e in graph.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, []):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            strong(v)
    return cycles


def test_imports_point_down(graph) -> None:  # noqa: ANN001
    upward = upward_imports(graph)
    assert not upward, "\n".join(upward)


def format_violations(graph: dict[str, list[tuple[str, int, bool]]]) -> list[str]:
    return [f"{m} imports {t} at line {line}" for m, edges in graph.items() if m.startswith("mhr_cli.formats")
            for t, line, _ in edges if not t.startswith("mhr_cli.formats")
            and not any(t == p or t.startswith(p + ".") for p in FORMATS_MAY_USE)]


def test_formats_only_encode(graph) -> None:  # noqa: ANN001
    bad = format_violations(graph)
    assert not bad, "a format must receive evaluated data, not evaluate:\n" + "\n".join(bad)


def test_no_import_cycles(graph) -> None:  # noqa: ANN001
    cycles = find_cycles(graph)
    assert not cycles, f"import cycles: {cycles}"


def test_function_level_imports_only_in_the_cli(graph) -> None:  # noqa: ANN001
    lazy = [f"{m} line {line} imports {t} inside a function" for m, edges in graph.items()
            if not m.startswith("mhr_cli.cli") for t, line, fn in edges if fn]
    assert not lazy, "import it at the top (a function-level import hides a cycle):\n" + "\n".join(lazy)


def test_the_job_toolkit_imports_no_pipeline(graph) -> None:  # noqa: ANN001
    """The engines, guard, staging and runner serve every pipeline and know none of them."""
    pipelines = ("mhr_cli.export", "mhr_cli.fit", "mhr_cli.smpl", "mhr_cli.motion")
    bad = [f"{m} imports {t} at line {line}" for m, edges in graph.items() if m.startswith("mhr_cli.distributed")
           for t, line, _ in edges if t.startswith(pipelines)]
    assert not bad, "\n".join(bad)


def format_lists(path: Path, known: set[str]) -> list[str]:
    """Literal tuples, lists and sets of two or more format names or extensions in a file."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            names = [e.value for e in node.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)]
            hits = [n for n in names if n.lower() in known]
            if len(hits) >= 2:
                out.append(f"{path.relative_to(ROOT)}:{node.lineno}: {hits}")
    return out


def test_the_registry_is_the_one_list_of_formats() -> None:
    from mhr_cli.formats import FORMATS

    known = {f.name for f in FORMATS.values()} | {e for f in FORMATS.values() for e in f.extensions}
    known -= {".npz", ".json"}   # parameter files are not formats of the registry
    files = [p for p in (ROOT / "mhr_cli").rglob("*.py")]
    bad = [hit for p in files for hit in format_lists(p, known)]
    assert not bad, "name formats through mhr_cli.formats (the registry), not in a list:\n" + "\n".join(bad)


def option_definitions() -> dict[str, list[str]]:
    """Every ``click.option("--name", …)`` of the CLI, by option name: where it is defined."""
    out: dict[str, list[str]] = {}
    for path in sorted((ROOT / "mhr_cli" / "cli").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "option":
                for a in node.args:
                    if isinstance(a, ast.Constant) and isinstance(a.value, str) and a.value.startswith("--"):
                        out.setdefault(a.value.split("/")[0], []).append(f"{path.name}:{node.lineno}")
    return out


def test_every_option_is_defined_once() -> None:
    twice = {name: where for name, where in option_definitions().items() if len(where) > 1}
    assert not twice, f"define a shared option once in cli/shared.py (or cli/batch.py): {twice}"


def test_the_checks_catch_a_bad_house(tmp_path: Path) -> None:
    """On a house with a cycle dodged by a function-level import and a format importing the
    kinematics, every check above would fail (they are not vacuous)."""
    files = {"mhr_cli/model.py": "from mhr_cli.params import x\n",
             "mhr_cli/params.py": "def f():\n    from mhr_cli.model import y\n",
             "mhr_cli/kinematics.py": "", "formats/usd.py": "from mhr_cli.kinematics import fk\n"}
    modules = {}
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
        modules[".".join((["mhr_cli"] if rel.startswith("formats") else []) + rel[:-3].split("/"))] = tmp_path / rel
    bad = {m: imports(p, modules, tmp_path) for m, p in modules.items()}
    assert find_cycles(bad) == [["mhr_cli.model", "mhr_cli.params"]]
    assert bad["mhr_cli.params"] == [("mhr_cli.model", 2, True)]
    assert format_violations(bad) == ["mhr_cli.formats.usd imports mhr_cli.kinematics at line 1"]
    assert upward_imports({"mhr_cli.kinematics": [("mhr_cli.formats.usd", 1, False)]}) == [
        "mhr_cli.kinematics (layer 2) imports mhr_cli.formats.usd (layer 4) at line 1"]


HELP_PROBE = """
import json, sys
from click.testing import CliRunner
from mhr_cli.cli import main
runner = CliRunner()
codes = [runner.invoke(main, args).exit_code for args in {argv}]
print(json.dumps({{"codes": codes, "loaded": sorted(m for m in ("numpy", "scipy", "pxr", "trimesh")
                                                    if m in sys.modules)}}))
"""


def test_help_loads_no_heavy_library() -> None:
    from mhr_cli.cli import main

    argv = [["--help"]] + [[name, "--help"] for name in sorted(main.commands)]
    argv += [[name, sub, "--help"] for name, cmd in sorted(main.commands.items())
             for sub in sorted(getattr(cmd, "commands", {}))]
    out = subprocess.run([sys.executable, "-c", HELP_PROBE.format(argv=argv)], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["codes"] == [0] * len(argv)
    assert result["loaded"] == [], f"`mhr ... --help` imported {result['loaded']}"
