"""The benchmarks run outside CI (minutes to hours), so a name they read from the project's own
modules that a change removed or renamed would only show when someone next runs them. Every
`alias.name` a benchmark reads from a project module it imports must exist in that module."""
import ast
import glob
import importlib
import os

import pytest
from conftest import benchmarks_on_path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytest.importorskip("torch", reason="the benchmarks import the training side")
pytest.importorskip("scipy", reason="the benchmarks import training.evaluate")
benchmarks_on_path()
PROJECT = ("dance_synth_addon", "training", "benchmarks", "tests")
LOCAL = {os.path.splitext(os.path.basename(p))[0] for d in ("benchmarks", "tests")
         for p in glob.glob(os.path.join(ROOT, d, "*.py"))}


def _project(module):
    return module.split(".")[0] in PROJECT or module in LOCAL


def _aliases(tree):
    """{alias: module name} of the project modules a file imports."""
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if _project(a.name):
                    out[a.asname or a.name] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module and _project(node.module) and node.level == 0:
            for a in node.names:
                full = f"{node.module}.{a.name}"
                try:
                    importlib.import_module(full)      # a submodule (from pkg import mod)
                except ImportError:
                    continue
                out[a.asname or a.name] = full
    return out


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(ROOT, "benchmarks", "*.py"))),
                         ids=os.path.basename)
def test_every_project_name_a_benchmark_reads_exists(path):
    tree = ast.parse(open(path).read(), path)
    aliases = _aliases(tree)
    missing = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
            mod = importlib.import_module(aliases[node.value.id])
            if not hasattr(mod, node.attr):
                missing.append(f"{node.value.id}.{node.attr} (line {node.lineno}: {aliases[node.value.id]})")
    assert not missing, f"{os.path.basename(path)} reads names its modules do not have: {missing}"
