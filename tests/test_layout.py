"""The layout's rules (issue 23), read from the source with ``ast``: one direction of
dependency between the packages, no import circle, no private name imported across a package.

The graph is of the ``omburo`` modules in host/, protocol/ and sim_hw/ (the folders
pyproject.toml maps to ``omburo.host``, ``omburo.protocol``, ``omburo.sim_hw``). An edge is
an import a module runs: at its top level, or in a function (a deferred import is still a
dependency: deferring it only hides a circle until the function runs). An import under
``if TYPE_CHECKING:`` is not run and is no edge.
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"host": "omburo.host", "protocol": "omburo.protocol", "sim_hw": "omburo.sim_hw"}


def module_name(path: Path) -> tuple[str, bool]:
    """The dotted name of a source file, and whether it is a package's ``__init__``."""
    rel = path.relative_to(ROOT)
    parts = [PACKAGES[rel.parts[0]], *rel.with_suffix("").parts[1:]]
    is_pkg = parts[-1] == "__init__"
    return ".".join(parts[:-1] if is_pkg else parts), is_pkg


def sources() -> dict[str, tuple[Path, bool]]:
    out = {}
    for folder in PACKAGES:
        for path in sorted((ROOT / folder).rglob("*.py")):
            name, is_pkg = module_name(path)
            out[name] = (path, is_pkg)
    return out


def _type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def imports(name: str, path: Path, is_pkg: bool) -> list[tuple[str, list[str], int]]:
    """(module, names imported from it, line) of every import the module runs."""
    package = name if is_pkg else name.rpartition(".")[0]
    found: list[tuple[str, list[str], int]] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _type_checking(child):
                for other in child.orelse:
                    visit(other)
                continue
            if isinstance(child, ast.Import):
                found.extend((a.name, [], child.lineno) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    base = base[: len(base) - (child.level - 1)]
                    mod = ".".join([*base, child.module] if child.module else base)
                else:
                    mod = child.module or ""
                found.append((mod, [a.name for a in child.names], child.lineno))
            visit(child)

    visit(ast.parse(path.read_text(), str(path)))
    return found


def graph() -> dict[str, set[str]]:
    """Module -> the omburo modules it imports (``from pkg import mod`` is an edge to mod)."""
    mods = sources()
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for name, (path, is_pkg) in mods.items():
        for mod, names, _ in imports(name, path, is_pkg):
            if not mod.startswith("omburo."):
                continue
            targets = [f"{mod}.{n}" for n in names if f"{mod}.{n}" in mods]
            if mod in mods and (len(targets) < len(names) or not names):
                targets.append(mod)
            edges[name].update(t for t in targets if t in mods and t != name)
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges[v]):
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
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            strong(v)
    return out


# Circles known and left to their own change, each with why. A new circle fails the test; a
# listed one that is gone fails it too, so that the entry goes with it.
KNOWN_CIRCLES: list[list[str]] = []


def assert_only_known(found: list[list[str]], known: list[list[str]], what: str) -> None:
    """No circle but the known ones, and each known one still there (else its entry goes)."""
    new = [c for c in found if c not in known]
    assert not new, f"{what} circles: " + "; ".join(" <-> ".join(c) for c in new)
    gone = [c for c in known if c not in found]
    assert not gone, f"no longer {what} circles (remove them from the known list): {gone}"


def test_no_import_circle() -> None:
    assert_only_known(cycles(graph()), KNOWN_CIRCLES, "import")


def test_the_cycle_finder_finds_a_planted_circle() -> None:
    # a test that cannot fail is a defect: the finder sees a circle of three and a self-free DAG
    planted = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(planted) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize(
    ("package", "never"),
    [
        ("omburo.sim_hw", "omburo.host"),
        ("omburo.protocol", "omburo.host"),
        ("omburo.protocol", "omburo.sim_hw"),
    ],
)
def test_one_direction_of_dependency(package: str, never: str) -> None:
    edges = graph()
    wrong = sorted(
        f"{m} -> {t}"
        for m, ts in edges.items()
        if m.startswith(package)
        for t in ts
        if t == never or t.startswith(never + ".")
    )
    assert not wrong, f"{package} imports {never}: {wrong}"


# Compiled extensions: private modules by their leading underscore, imported by the package
# that builds them and the tests; not a private name of another module.
EXTENSIONS = {"omburo.sim_hw._plant", "omburo.sim_hw._simavr", "omburo.host._firmware"}


def _top(name: str) -> str:
    """The sub-package a module belongs to: omburo.sim_hw.plant.dynamics -> omburo.sim_hw.plant."""
    parts = name.split(".")
    return ".".join(parts[:3])


def private_attributes(name: str, path: Path, is_pkg: bool) -> list[tuple[str, int]]:
    """``alias._name`` where ``alias`` is an omburo module this one imported (any form)."""
    mods = sources()
    package = name if is_pkg else name.rpartition(".")[0]
    tree = ast.parse(path.read_text(), str(path))
    alias: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.asname and a.name in mods:
                    alias[a.asname] = a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            for a in node.names:
                if f"{mod}.{a.name}" in mods:
                    alias[a.asname or a.name] = f"{mod}.{a.name}"
    return [
        (f"{alias[n.value.id]}.{n.attr}", n.lineno)
        for n in ast.walk(tree)
        if isinstance(n, ast.Attribute)
        and isinstance(n.value, ast.Name)
        and n.value.id in alias
        and n.attr.startswith("_")
        and not n.attr.startswith("__")
        and _top(alias[n.value.id]) != _top(name)
    ]


def test_no_private_name_imported_across_a_package() -> None:
    mods = sources()
    wrong = []
    for name, (path, is_pkg) in mods.items():
        for mod, names, line in imports(name, path, is_pkg):
            if not mod.startswith("omburo.") or _top(mod) == _top(name):
                continue
            for n in names:
                if n.startswith("_") and f"{mod}.{n}" not in EXTENSIONS:
                    wrong.append(f"{path.relative_to(ROOT)}:{line}: {mod}.{n}")
        for what, line in private_attributes(name, path, is_pkg):
            wrong.append(f"{path.relative_to(ROOT)}:{line}: {what}")
    assert not wrong, "private names imported across a package: " + ", ".join(wrong)


# ---- A README per folder, naming what is in it --------------------------------------------

# Inputs named by their hash, described by their folder's parent (tests/fuzz/regressions/)
UNNAMED = ("tests/fuzz/regressions/",)


def tracked_files() -> list[str]:
    try:
        out = subprocess.run(
            ["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the tracked files are unknown")
    return [f for f in out.split("\0") if f and (ROOT / f).exists()]


def folder_entries() -> dict[str, set[str]]:
    """Folder (relative, '' the root) -> the names of its tracked files and sub-folders."""
    entries: dict[str, set[str]] = {}
    for f in tracked_files():
        parts = f.split("/")
        for k in range(len(parts)):
            folder = "/".join(parts[:k])
            entries.setdefault(folder, set())
            if k < len(parts) - 1:
                entries[folder].add(parts[k] + "/")
            else:
                entries[folder].add(parts[k])
    return entries


def _needs_naming(name: str) -> bool:
    """Entries a README must name: not itself, a package's __init__, a test file (its own
    docstring says what it checks) or a dotfile."""
    return not (
        name in ("README.md", "__init__.py")
        or (name.startswith("test_") and name.endswith(".py"))
        or name.startswith(".")
    )


def _named(name: str, text: str) -> bool:
    """A folder by ``name/``, a file by its whole name (not inside a longer one)."""
    if name.endswith("/"):
        return name in text
    return re.search(rf"(?<![\w.-]){re.escape(name)}(?![\w-])", text) is not None


def test_every_folder_has_a_readme_naming_what_is_in_it() -> None:
    missing, unnamed = [], []
    for folder, names in sorted(folder_entries().items()):
        if folder.startswith(UNNAMED) and folder.rstrip("/") + "/" != UNNAMED[0]:
            continue
        readme = ROOT / folder / "README.md"
        if not readme.is_file():
            missing.append(folder or ".")
            continue
        text = readme.read_text()
        for name in sorted(names):
            if _needs_naming(name) and not _named(name, text):
                unnamed.append(f"{folder or '.'}/{name}")
    assert not missing, f"folders without a README.md: {missing}"
    assert not unnamed, f"not named in their folder's README.md: {unnamed}"


# ---- The C: no include circle between modules (a module: X.c with X.h) --------------------

C_FOLDERS = ("firmware", "sim_hw/csrc", "sim_hw/simavr", "host/firmware/csrc")
INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"', re.M)

# Circles known and left to their own change (none now: plant.c's types for the drive train
# and the IMU's errors are in servo_law.h and imu_model.h, app_t in app/app_state.h).
KNOWN_C_CIRCLES: list[list[str]] = []


def c_graph() -> dict[str, set[str]]:
    """Module (path without suffix) -> the modules its .c and .h include; a header is looked
    for beside the includer, then under firmware/ (the firmware's -I)."""
    files = [p for folder in C_FOLDERS for p in sorted((ROOT / folder).rglob("*.[ch]"))]
    edges: dict[str, set[str]] = {}
    for path in files:
        name = path.relative_to(ROOT).with_suffix("").as_posix()
        edges.setdefault(name, set())
        for inc in INCLUDE.findall(path.read_text()):
            for base in (path.parent, ROOT / "firmware"):
                target = (base / inc).resolve()
                if target.is_file():
                    dep = target.relative_to(ROOT).with_suffix("").as_posix()
                    if dep != name:
                        edges[name].add(dep)
                    break
    for deps in edges.values():
        deps &= edges.keys()
    return edges


def test_no_include_circle_in_the_c() -> None:
    assert_only_known(cycles(c_graph()), KNOWN_C_CIRCLES, "include")


# ---- The C the plant's cffi reads: a cffi region is one the builder reads ------------------


def test_the_plants_cffi_regions_are_the_headers_its_builder_reads() -> None:
    """A header of sim_hw/csrc with ``// @cffi-begin`` declares what Python calls: its builder
    (sim_hw/ffi/plant_build.py, CDEF_HEADERS) must read it, and every header it reads must
    have a region. drivetrain.h kept a region the builder never read, so its declarations
    looked callable from Python and were not (planted: the markers put back fail this)."""
    from omburo.sim_hw.ffi import plant_build  # type: ignore[attr-defined]

    marked = {p.name for p in (ROOT / "sim_hw" / "csrc").glob("*.h")
              if "// @cffi-begin" in p.read_text()}  # fmt: skip
    assert marked == set(plant_build.CDEF_HEADERS)
