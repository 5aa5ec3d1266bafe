"""The layers are true: every import of the package (module level and inside functions)
goes down a floor or stays on its own (``ekt_transient._layers.LAYERS``), the README's
layer table is that one, and ``import ekt_transient`` imports no figures."""
import ast
import re
import subprocess
import sys
from pathlib import Path

from ekt_transient._layers import LAYERS, UPWARD, floor_of

PACKAGE = Path(__file__).resolve().parents[1] / "ekt_transient"
README = PACKAGE.parent / "README.md"
SUBPACKAGES = ("plotting", "fileio", "xsection")


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] if rel.parts[0] in SUBPACKAGES else path.stem


def imported_modules(path: Path):
    """(line, module of the package) for every import in the file, at any depth."""
    sub = path.parent.name if path.parent.name in SUBPACKAGES else None
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level == 0:
                parts = (node.module or "").split(".")
                if parts[0] != "ekt_transient":
                    continue
                parts = parts[1:]
            else:
                # a relative import: from a subpackage, one dot is the subpackage itself
                base = [sub] if sub and node.level == 1 else []
                parts = base + ((node.module or "").split(".") if node.module else [])
            if parts:
                yield node.lineno, parts[0]
            else:   # from . import kernels, closures
                for alias in node.names:
                    yield node.lineno, alias.name
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "ekt_transient" and len(parts) > 1:
                    yield node.lineno, parts[1]


def test_every_module_is_on_a_floor():
    modules = {module_name(p) for p in PACKAGE.rglob("*.py")}
    listed = {m for _, ms in LAYERS for m in ms}
    assert modules == listed, (modules - listed, listed - modules)


def test_no_module_imports_from_a_floor_above_its_own():
    upward = []
    used_exceptions = set()
    for path in sorted(PACKAGE.rglob("*.py")):
        source = module_name(path)
        for line, target in imported_modules(path):
            if target == source:
                continue
            if floor_of(target) > floor_of(source):
                if (source, target) in UPWARD:
                    used_exceptions.add((source, target))
                    continue
                upward.append(f"{path.relative_to(PACKAGE)}:{line} imports {target}"
                              f" ({LAYERS[floor_of(target)][0]}) from {LAYERS[floor_of(source)][0]}")
    assert not upward, "\n".join(upward)
    assert used_exceptions == set(UPWARD), set(UPWARD) - used_exceptions   # none stale


def readme_layers():
    """The README's layer table: [(floor, {module, ...})], in its order."""
    text = README.read_text()
    table = text[text.index("| layer (lowest first"):].split("\n\n")[0].splitlines()[2:]
    out = []
    for row in table:
        floor, modules = (cell.strip() for cell in row.strip("|").split("|"))
        names = set(re.findall(r"`([\w]+)(?:\.py|/)`", modules))
        out.append((floor, names))
    return out


def test_the_readme_shows_the_layers_the_test_enforces():
    assert readme_layers() == [(floor, set(ms) - {"_layers", "__init__", "__main__"})
                               for floor, ms in LAYERS]


def test_importing_the_package_imports_no_figures():
    code = ("import sys, ekt_transient; "
            "print(sorted(m for m in sys.modules if m.startswith(('ekt_transient.plotting',"
            " 'matplotlib'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
