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
    it back (the layering cli → run/builder → overrides → scenarios → systems → tasks/hierarchy)."""
    graph = import_graph()
    assert "drake_prioctl.scenarios" in graph and graph["drake_prioctl.cli"]
    assert find_cycle(graph) is None, " → ".join(find_cycle(graph))


def test_cycle_finder_finds_a_cycle():
    """The cycle finder reports a cycle when there is one, so the test above can fail."""
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_layering():
    """The math and the systems never import the layers above them."""
    graph = import_graph()
    above = {"drake_prioctl.cli", "drake_prioctl.run", "drake_prioctl.builder"}
    for name, deps in graph.items():
        if name.startswith("drake_prioctl.systems") or name in (
            "drake_prioctl.hierarchy",
            "drake_prioctl.tasks",
        ):
            assert not deps & (above | {"drake_prioctl.scenarios", "drake_prioctl.overrides"}), (
                name,
                deps,
            )
    assert graph["drake_prioctl.hierarchy"] <= {"drake_prioctl.errors"}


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
