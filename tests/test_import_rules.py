"""The import rules of docs/architecture.md, read from the source (ast): no stage imports another
stage, and no module reaches another module's private (`_name`) names."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("sepsis_rl", "pipelines", "cli")
STAGES = ROOT / "pipelines" / "stages"
NOT_STAGES = {"__init__", "config"}  # config.py: the stages' config models, which the CLI reads too


def _modules(*folders: Path) -> list[Path]:
    return sorted(path for folder in folders for path in folder.rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported_modules(tree: ast.AST, module: str) -> list[tuple[int, str]]:
    """(line, dotted name) of every module an import statement may load, at any depth of the file;
    `from a import b` gives both a and a.b (b may be a module)."""
    package = module.split(".")[:-1]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # `from . import x` in a.b.c is from a.b; `from .. import x` from a
                base = ".".join([*package[: len(package) - node.level + 1], *([base] if base else [])])
            found += [(node.lineno, base)] + [(node.lineno, f"{base}.{alias.name}") for alias in node.names]
    return found


def stage_imports(path: Path, source: str) -> list[str]:
    """The other stages that the stage at `path`, of text `source`, imports."""
    module = _module_name(path)
    stages = {
        f"pipelines.stages.{stage.stem}" for stage in STAGES.glob("*.py") if stage.stem not in NOT_STAGES
    }
    return [
        f"{path.relative_to(ROOT)}:{line}: imports {name}"
        for line, name in _imported_modules(ast.parse(source), module)
        if name in stages and name != module
    ]


def private_imports(path: Path, source: str) -> list[str]:
    """In the module at `path`, of text `source`: `from M import _name`, and `alias._name` on a name
    bound by an import from this project."""
    tree = ast.parse(source)
    found, project_names = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").split(".")[0] in PACKAGES):
            for alias in node.names:
                project_names.add(alias.asname or alias.name)
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    found.append(
                        f"{path.relative_to(ROOT)}:{node.lineno}: imports {node.module}.{alias.name}"
                    )
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in PACKAGES:
                    project_names.add(alias.asname or alias.name.split(".")[0])
                    if any(
                        part.startswith("_") and not part.startswith("__") for part in alias.name.split(".")
                    ):
                        found.append(f"{path.relative_to(ROOT)}:{node.lineno}: imports {alias.name}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            base = node.value
            while isinstance(base, ast.Attribute):
                base = base.value
            if isinstance(base, ast.Name) and base.id in project_names:
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: reaches {ast.unparse(node)}")
    return found


def test_no_stage_imports_another_stage():
    stages = [path for path in STAGES.glob("*.py") if path.stem not in NOT_STAGES]
    assert len(stages) >= 8  # the rule holds over the stages, not over an empty folder
    assert [line for path in stages for line in stage_imports(path, path.read_text())] == []


def test_no_module_imports_another_modules_private_names():
    modules = _modules(*(ROOT / folder for folder in (*PACKAGES, "benchmarks")))
    assert [line for path in modules for line in private_imports(path, path.read_text())] == []


@pytest.mark.parametrize(
    "source, found",
    [
        ("from pipelines.stages.fit_reward import load_model\n", 1),
        ("def f():\n    from pipelines.stages.evaluate import logged_steps\n", 1),
        ("from pipelines.stages import evaluate\n", 1),
        ("from . import evaluate\n", 1),
        ("from ..stages.evaluate import logged_steps\n", 1),
        ("import pipelines.stages.evaluate as other\n", 1),
        (
            "from pipelines.stages.config import FitRewardConfig\nfrom pipelines.run.artifacts import RunFolder\n",
            0,
        ),
    ],
)
def test_the_stage_rule_sees_every_form_of_import(source, found):
    assert len(stage_imports(STAGES / "relabel.py", source)) == found


@pytest.mark.parametrize(
    "source, found",
    [
        ("from pipelines.studies.experiment import _Plan\n", 1),
        ("from pipelines.studies import experiment\nexperiment._Plan\n", 1),
        ("import pipelines.studies.experiment\npipelines.studies.experiment._Plan\n", 1),
        ("from .experiment import _Plan\n", 1),
        ("import os\nos._exit(0)\n", 0),  # the standard library's names are its own business
        ("from __future__ import annotations\nclass A:\n    def f(self):\n        return self._x\n", 0),
    ],
)
def test_the_private_rule_sees_imports_and_attribute_access(source, found):
    assert len(private_imports(STAGES / "relabel.py", source)) == found
