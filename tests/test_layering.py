"""Layers import downwards only (docs/design.md): base <- data <- models <- analysis / training / evaluation <- study
<- jobs / grasping / sessions <- api <- ui. The UI (repsam_ui) reaches the engine through backend.api alone and never
imports torch.

Every import counts, at module level or inside a function, so a layer cannot be crossed by hiding the import.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package or module (dotted) -> layer rank; the longest matching prefix decides
LAYERS: dict[str, int] = {
    "backend": 0,  # backend/__init__.py
    "backend.errors": 0,
    "backend.paths": 0,
    "backend.atomic": 0,
    "backend.config_json": 0,
    "backend.config_cli": 0,
    "backend.machine": 0,
    "backend.data": 1,
    "backend.models": 2,
    "backend.analysis": 3,
    "backend.training": 3,
    "backend.evaluation": 3,
    "backend.sequences": 3,
    "backend.export": 3,  # ONNX export + the torch-free runtime (reads models only)
    "backend.study": 4,  # the experiment suites: built on fine-tuning and evaluation, run as jobs from above
    "backend.jobs": 5,
    "backend.grasping": 5,
    "backend.sessions": 5,
    "backend.api": 6,
    "backend.facade": 6,  # the parts of backend.api.Engine
    "repsam_ui": 7,
}
UI = "repsam_ui"
UI_MAY_IMPORT = ("backend.api", "backend.config_json", UI)  # besides the standard library, third-party packages
# and the torch-free config helpers every layer shares
UI_FORBIDDEN_LIBRARIES = ("torch", "torchvision", "transformers", "peft")  # all of them load torch


@dataclass(frozen=True)
class Violation:
    """One import that goes the wrong way: `path`:`line` imports `module`."""

    path: Path
    line: int
    module: str
    why: str

    def __str__(self) -> str:
        rel = self.path.relative_to(ROOT) if self.path.is_relative_to(ROOT) else self.path
        return f"{rel}:{self.line}: imports {self.module} ({self.why})"


def module_name(path: Path, root: Path) -> str:
    """The dotted module a source file under `root` defines (`backend/models/__init__.py` -> `backend.models`)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path, root: Path) -> list[tuple[int, str]]:
    """(line, dotted module) of every import in a file: module level, in functions, under `if TYPE_CHECKING`.

    `from pkg import name` counts as importing `pkg.name` when that is a module or package under `root`, else `pkg`;
    relative imports are resolved against the file's own package.
    """
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    own = module_name(path, root).split(".")
    package = own if path.name == "__init__.py" else own[:-1]
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package[: len(package) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                is_module = (root / Path(*sub.split("."))).with_suffix(".py").exists() or \
                    (root / Path(*sub.split("."))).is_dir()
                out.append((node.lineno, sub if is_module else base))
    return out


def layer_of(module: str) -> tuple[str, int] | None:
    """(the LAYERS key, its rank) of a project module; None for the standard library and third-party packages."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        key = ".".join(parts[:n])
        if key in LAYERS:
            return key, LAYERS[key]
    return None


def violations(files: list[Path], root: Path) -> list[Violation]:
    """Every import in `files` (under `root`) that reaches a higher layer, or that the UI may not make."""
    bad: list[Violation] = []
    for path in files:
        here = layer_of(module_name(path, root))
        if here is None:
            continue
        for line, mod in imports_of(path, root):
            if here[0] == UI:
                if mod.split(".")[0] in UI_FORBIDDEN_LIBRARIES:
                    bad.append(Violation(path, line, mod, "the UI never imports torch"))
                elif layer_of(mod) is not None and not any(mod == m or mod.startswith(m + ".") for m in UI_MAY_IMPORT):
                    bad.append(Violation(path, line, mod, "the UI reaches the engine only through backend.api"))
                continue
            there = layer_of(mod)
            if there is not None and there[1] > here[1]:
                bad.append(Violation(path, line, mod, f"layer {here[0]} may not import the layer above it, {there[0]}"))
    return bad


def project_files() -> list[Path]:
    return sorted(p for top in ("backend", UI) for p in (ROOT / top).rglob("*.py"))


def test_every_import_goes_down_the_layers():
    files = project_files()
    assert len(files) > 100  # the walk found the packages
    bad = violations(files, ROOT)
    assert not bad, "imports against the layering (docs/design.md):\n" + "\n".join(map(str, bad))


def _tree(tmp_path: Path, files: dict[str, str]) -> list[Path]:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return sorted(tmp_path.rglob("*.py"))


def test_the_checker_names_file_line_and_import_of_each_violation(tmp_path):
    files = _tree(tmp_path, {
        "backend/__init__.py": "",
        "backend/errors.py": "",
        "backend/api.py": "from backend.models import registry\n",
        "backend/models/__init__.py": "",
        "backend/models/registry.py": "import numpy\nfrom backend.errors import X\n",
        "backend/models/adapters.py": "import json\n\ndef f():\n    from backend.training.config import AdapterConfig\n",
        "backend/models/loading.py": "from . import registry\nfrom ..training import run\n",
        "backend/training/__init__.py": "",
        "backend/training/config.py": "from backend.models import registry\n",
        "backend/training/run.py": "def f():\n    from backend.study.suite import SUITES\n",
        "backend/study/__init__.py": "",
        "backend/study/suite.py": "from backend.training import run\nfrom backend.jobs.client import JobQueue\n",
        "backend/jobs/__init__.py": "",
        "backend/jobs/driver.py": "from backend.study import suite\n",
        "backend/data/__init__.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import backend.api\n",
        "repsam_ui/__init__.py": "",
        "repsam_ui/panel.py": "import viser\nfrom backend import api\nfrom repsam_ui import state\n",
        "repsam_ui/state.py": "def f():\n    import torch\n    from backend.models.prompt import Prompt\n",
    })
    found = {(str(v.path.relative_to(tmp_path)), v.line, v.module) for v in violations(files, tmp_path)}
    assert found == {
        ("backend/models/adapters.py", 4, "backend.training.config"),  # a function-level import counts
        ("backend/models/loading.py", 2, "backend.training.run"),  # relative imports are resolved
        ("backend/data/__init__.py", 3, "backend.api"),  # so does one made for type checking only
        ("backend/training/run.py", 2, "backend.study.suite"),  # fine-tuning is below the study
        ("backend/study/suite.py", 2, "backend.jobs.client"),  # the study is below the job queue
        ("repsam_ui/state.py", 2, "torch"),
        ("repsam_ui/state.py", 3, "backend.models.prompt"),
    }
    text = str(next(v for v in violations(files, tmp_path) if v.line == 4))
    assert "adapters.py:4: imports backend.training.config" in text and "models" in text and "training" in text


@pytest.mark.parametrize("module, layer", [
    ("backend.errors", "backend.errors"), ("backend.models.run_folder", "backend.models"),
    ("backend.training.pretrain.loop", "backend.training"), ("backend.study.suite", "backend.study"),
    ("backend.api", "backend.api"),
    ("repsam_ui.server", "repsam_ui"), ("numpy", None), ("backend_other", None),
])
def test_layer_of_takes_the_longest_prefix(module, layer):
    got = layer_of(module)
    assert (got[0] if got else None) == layer


def import_cycles(files: list[Path], root: Path) -> list[list[str]]:
    """Groups of project modules that import each other, directly or round a loop (function-level imports count)."""
    mods = {module_name(p, root): p for p in files}
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        for _, dep in imports_of(p, root):
            parts = dep.split(".")
            target = next((".".join(parts[:n]) for n in range(len(parts), 0, -1) if ".".join(parts[:n]) in mods), None)
            if target is not None and target != m:
                graph[m].add(target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles_hidden_in_functions():
    cycles = import_cycles(project_files(), ROOT)
    assert not cycles, "modules that import each other (move the shared piece down):\n" + "\n".join(map(str, cycles))


def test_the_cycle_finder_sees_a_cycle_through_a_function_level_import(tmp_path):
    files = _tree(tmp_path, {
        "backend/__init__.py": "",
        "backend/models/__init__.py": "",
        "backend/models/a.py": "from backend.models import b\n",
        "backend/models/b.py": "def f():\n    from backend.models.c import g\n",
        "backend/models/c.py": "import backend.models.a\n",
        "backend/models/d.py": "from backend.models import a\n",
    })
    assert import_cycles(files, tmp_path) == [["backend.models.a", "backend.models.b", "backend.models.c"]]


# -- methods are a registry: no code outside it branches on a method's name ------------------------------------
METHOD_REGISTRY = "backend/models/methods"  # one file per method; the only place that knows a method by its name


def method_dispatches(files: list[Path], root: Path) -> list[Violation]:
    """Every comparison of a method (a name or attribute called `method`) with a string literal (`==`, `!=`) or a
    literal collection of strings (`in`, `not in`) in `files` outside backend/models/methods: such a branch belongs
    in the method's own file (a hook or a `Method` attribute, read through `get_method`)."""
    def is_method(node: ast.AST) -> bool:
        return (isinstance(node, ast.Name) and node.id == "method") or \
            (isinstance(node, ast.Attribute) and node.attr == "method")

    def is_names(node: ast.AST) -> bool:
        if isinstance(node, ast.Constant):
            return isinstance(node.value, str)
        return isinstance(node, (ast.Tuple, ast.List, ast.Set)) and bool(node.elts) and all(
            isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts)

    bad: list[Violation] = []
    for path in files:
        rel = path.relative_to(root).as_posix()
        if rel.startswith(METHOD_REGISTRY + "/"):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if not isinstance(node, ast.Compare):
                continue
            operands = [node.left, *node.comparators]
            if not all(isinstance(op, (ast.Eq, ast.NotEq, ast.In, ast.NotIn)) for op in node.ops):
                continue
            if any(is_method(a) for a in operands) and any(is_names(a) for a in operands):
                bad.append(Violation(path, node.lineno, ast.unparse(node),
                                     "dispatch on a method's name: give the method a hook or an attribute"))
    return bad


def test_no_method_name_dispatch_outside_the_registry():
    bad = method_dispatches(project_files(), ROOT)
    assert not bad, "branches on a method's name (backend/models/methods owns them):\n" + "\n".join(map(str, bad))


def test_the_dispatch_checker_sees_each_form_and_spares_the_registry(tmp_path):
    files = _tree(tmp_path, {
        "backend/training/trainer.py": ("if cfg.adapter.method == 'adalora':\n    pass\n"
                                        "x = method in ('lora', 'dora')\n"
                                        "y = v.method != 'zero-shot'\n"
                                        "z = method not in PEFT_METHODS\n"  # a named set is the registry's answer
                                        "w = trial.method == other.method\n"
                                        "u = kind == 'lora'\n"),
        "backend/models/methods/lora.py": "if cfg.method == 'lora':\n    pass\n",
    })
    found = {(str(v.path.relative_to(tmp_path)), v.line) for v in method_dispatches(files, tmp_path)}
    assert found == {("backend/training/trainer.py", 1), ("backend/training/trainer.py", 3),
                     ("backend/training/trainer.py", 4)}


def config_idiom_violations(files: list[Path], root: Path) -> list[str]:
    """Each dataclass named *Config that is not a `JsonConfig` or that raises a bare ValueError (not ConfigError)."""
    bad: list[str] = []
    for path in files:
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if not (isinstance(node, ast.ClassDef) and node.name.endswith("Config") and any(
                    "dataclass" in ast.unparse(d) for d in node.decorator_list)):
                continue
            where = f"{path.relative_to(root)}:{node.lineno}: {node.name}"
            if not any(ast.unparse(b).split(".")[-1] == "JsonConfig" for b in node.bases):
                bad.append(f"{where} is not a JsonConfig")
            for sub in ast.walk(node):
                if isinstance(sub, ast.Raise) and sub.exc is not None and ast.unparse(sub.exc).startswith("ValueError"):
                    bad.append(f"{where} raises a bare ValueError at line {sub.lineno} (use require() / ConfigError)")
    return bad


def test_every_config_is_a_json_config_validated_with_config_errors():
    files = [*project_files(), ROOT / "app.py"]
    bad = config_idiom_violations(files, ROOT)
    assert not bad, "configs off the one idiom (docs/maintaining.md, adding a config field):\n" + "\n".join(bad)


def test_the_config_checker_sees_a_plain_dataclass_and_a_bare_value_error(tmp_path):
    files = _tree(tmp_path, {
        "backend/a.py": "@dataclass\nclass AConfig:\n    x: int = 1\n",
        "backend/b.py": ("@dataclass(frozen=True)\nclass BConfig(JsonConfig):\n    x: int = 1\n\n"
                         "    def __post_init__(self):\n        if self.x < 0:\n            raise ValueError('x')\n"),
        "backend/c.py": "@dataclass\nclass CConfig(JsonConfig):\n    x: int = 1\n\nclass NotConfig:\n    pass\n",
    })
    assert config_idiom_violations(files, tmp_path) == [
        "backend/a.py:2: AConfig is not a JsonConfig",
        "backend/b.py:2: BConfig raises a bare ValueError at line 7 (use require() / ConfigError)"]
