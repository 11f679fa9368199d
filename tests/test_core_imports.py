"""core/ must import only the standard library and numpy (parsed with ast, not grep)."""
import ast
import os
import sys

from conftest import ROOT

CORE = os.path.join(ROOT, "dance_synth_addon", "core")
ALLOWED = set(sys.stdlib_module_names) | {"numpy"}


def imports_of(path):
    tree = ast.parse(open(path, encoding="utf-8").read(), path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                yield node.lineno, node.module.split(".")[0]
            elif node.level > 1:  # `from ..x import` climbs out of core into bpy-land
                yield node.lineno, "..(outside core)"


def test_core_imports_only_stdlib_and_numpy():
    bad = []
    files = [os.path.join(CORE, f) for f in os.listdir(CORE) if f.endswith(".py")]
    assert len(files) >= 10
    for f in files:
        for line, mod in imports_of(f):
            if mod not in ALLOWED:
                bad.append(f"{os.path.basename(f)}:{line} imports {mod}")
    assert not bad, "\n".join(bad)


def test_checker_catches_a_bad_import(tmp_path):
    p = tmp_path / "x.py"
    p.write_text("import os\nimport torch\nfrom bpy import types\nfrom ..ops import x\n")
    mods = [m for _, m in imports_of(str(p))]
    assert [m for m in mods if m not in ALLOWED] == ["torch", "bpy", "..(outside core)"]
