"""The package layout: imports run one way, and the README's layout section matches the tree."""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "drake_prioctl"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Each module of drake_prioctl → the drake_prioctl modules it imports, anywhere in it
    (function-level imports included: a lazy import is still a dependency)."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                # `from drake_prioctl.systems import observer` imports a module, or a name.
                targets = [
                    f"{node.module}.{alias.name}"
                    if f"{node.module}.{alias.name}" in modules
                    else node.module
                    for alias in node.names
                ]
            else:
                continue
            deps |= {t for t in targets if t in modules and t != name}
        graph[name] = deps - {"drake_prioctl"}  # the package __init__ holds only metadata
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of `graph` as a list of nodes (first = last), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == 1:
                return path[path.index(dep) :] + [dep]
            if dep not in state and (cycle := visit(dep)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_import_graph_has_no_cycle():
    """No module of drake_prioctl imports, directly or through others, a module that imports
    it back."""
    graph = import_graph()
    assert "drake_prioctl.scenarios" in graph and graph["drake_prioctl.cli"]
    assert find_cycle(graph) is None, " → ".join(find_cycle(graph))


def test_cycle_finder_finds_a_cycle():
    """The cycle finder reports a cycle when there is one, so the test above can fail."""
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


#: The data and descriptions both sides read: they import only each other. The robot
#: descriptions (drake_prioctl/robots/) are data too: the model plant and the simulated plant
#: are both built from them.
NEUTRAL = {
    f"drake_prioctl.{name}"
    for name in (
        "errors",
        "scenarios",
        "scenario_checks",
        "scenario_world",
        "schema_check",
        "models",
        "filters",
    )
} | {_module_name(p) for p in (PACKAGE / "robots").glob("*.py")}


def _in(name: str, folder: str) -> bool:
    return name == f"drake_prioctl.{folder}" or name.startswith(f"drake_prioctl.{folder}.")


def folder_violations(graph: dict[str, set[str]]) -> list[str]:
    """Every import that breaks the folder rules, as "module → module (rule)"."""
    found = []
    for name, deps in graph.items():
        for dep in sorted(deps):
            rule = None
            if _in(name, "controller") and not (_in(dep, "controller") or _in(dep, "fast")):
                if dep not in NEUTRAL:
                    rule = "the controller imports only itself, the kernels and the data"
            elif _in(name, "world") and not _in(dep, "world") and dep not in NEUTRAL:
                rule = "the world imports only itself and the data"
            elif _in(name, "fast") and not _in(dep, "fast"):
                rule = "the kernels import nothing of the package"
            elif name in NEUTRAL and dep not in NEUTRAL:
                rule = "the data imports no system"
            if rule:
                found.append(f"{name} → {dep} ({rule})")
    return found


def test_folders_show_the_architecture():
    """The controller never imports the world and the world never imports the controller; the
    compiled kernels import nothing of the package; the scenario data and the robot models
    import no system. The controller's math reference (eqs 6–15: hierarchy, bases,
    level_inertia) imports only itself and the errors."""
    graph = import_graph()
    assert graph["drake_prioctl.controller.diagram"] and graph["drake_prioctl.world.station"]
    assert folder_violations(graph) == []
    reference = {
        f"drake_prioctl.controller.{name}" for name in ("hierarchy", "bases", "level_inertia")
    }
    for name in reference:
        assert graph[name] <= reference | {"drake_prioctl.errors"}, (name, graph[name])


def test_folder_rules_can_fail():
    """Each folder rule reports an import that breaks it."""
    broken = {
        "drake_prioctl.controller.diagram": {"drake_prioctl.world.station"},
        "drake_prioctl.world.station": {"drake_prioctl.controller.observer"},
        "drake_prioctl.fast.jit": {"drake_prioctl.errors"},
        "drake_prioctl.scenarios": {"drake_prioctl.controller.observer"},
        "drake_prioctl.controller.tasks": {"drake_prioctl.models"},
    }
    assert len(folder_violations(broken)) == 4


MAX_LINES = 500


def test_no_module_is_a_room_of_its_own():
    """No module is over about 500 lines: one that grows past it is split by concern."""
    long = {
        str(p.relative_to(ROOT)): n
        for p in PACKAGE.rglob("*.py")
        if (n := len(p.read_text().splitlines())) > MAX_LINES
    }
    assert long == {}


def test_readme_layout_matches_the_tree():
    """Every module and folder of the package is in the README's layout section, and every
    path listed there exists."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Layout\n\n```text\n(.*?)```", text, flags=re.S).group(1)
    listed = set()
    for line in block.splitlines():
        first = line.split()[0] if line.split() else ""
        if first.startswith("drake_prioctl/"):
            listed.add(first)
        else:  # a line of top-level folders: "models/ diagrams/ docs/ tests/"
            listed |= {word for word in line.split() if word.endswith("/")}
    for path in listed:
        assert (ROOT / path).exists(), f"README lists {path}, which does not exist"
    modules = {f"drake_prioctl/{p.name}" for p in PACKAGE.glob("*.py") if p.name != "__init__.py"}
    folders = {f"drake_prioctl/{p.name}/" for p in PACKAGE.iterdir() if p.is_dir()}
    folders.discard("drake_prioctl/__pycache__/")
    missing = (modules | folders) - listed
    assert not missing, f"not in the README's layout: {sorted(missing)}"
    top = {f"{p.name}/" for p in ROOT.iterdir() if p.is_dir() and not p.name.startswith(".")}
    for folder in ("models/", "diagrams/", "docs/", "tests/"):
        assert folder in top and folder in listed


def test_readme_links_stay_in_the_repository():
    """The README links nothing outside the repository's own files (no ../ paths)."""
    text = (ROOT / "README.md").read_text()
    assert "../" not in text
    for target in re.findall(r"\]\(([^)#]+)\)", text):
        if not target.startswith("http"):
            assert (ROOT / target).exists(), target


def test_docs_links_resolve():
    """Every relative link of the docs pages (images, other pages, the code) exists, read from
    the page's own folder, and the README links every page."""
    readme = (ROOT / "README.md").read_text()
    for page in (ROOT / "docs").glob("*.md"):
        for target in re.findall(r"\]\(([^)#]+)\)", page.read_text()):
            if not target.startswith("http"):
                assert (page.parent / target).exists(), f"{page.name}: {target}"
        assert f"(docs/{page.name})" in readme, f"the README does not link docs/{page.name}"


def test_every_package_folder_is_in_the_wheel():
    """Each folder of drake_prioctl with an __init__.py is listed in pyproject.toml's packages,
    so the wheel carries it (setuptools takes only the listed ones)."""
    import tomllib

    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    folders = {_module_name(p.parent) for p in PACKAGE.rglob("__init__.py")}
    assert folders - listed == set()
