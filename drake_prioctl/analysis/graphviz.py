"""The diagrams of shipped scenarios as graphviz files, stable from one process to the next."""

import re
import shutil
import subprocess
from pathlib import Path

_CHECKOUT = Path(__file__).resolve().parent.parent.parent
#: The checkout's diagrams/ (committed); from an installed wheel, ./diagrams.
DIAGRAM_DIR = (
    _CHECKOUT / "diagrams" if (_CHECKOUT / "pyproject.toml").is_file() else Path("diagrams")
)


def stable_graphviz(dot: str) -> str:
    """`dot` with Drake's system ids renumbered by first appearance.

    GetGraphvizString names nodes and clusters after system ids, which depend on how many systems
    the process created before, and lists edges in an order that varies between processes;
    renumbering and sorting the edges make the file a function of the diagram alone.
    """
    ids: dict[str, str] = {}

    def renumber(match: re.Match) -> str:
        key = match.group(2)
        ids.setdefault(key, str(len(ids)))
        return match.group(1) + ids[key]

    lines = re.sub(r"(digraph _|clusters|cluster|\bs)(\d+)", renumber, dot).split("\n")
    # Edges come in an order that varies between processes: sort each run of edge lines.
    out: list[str] = []
    run: list[str] = []
    for line in lines + [""]:
        if " -> " in line:
            run.append(line)
            continue
        out += sorted(run)
        run = []
        out.append(line)
    return "\n".join(out[:-1])


def write_diagram(name: str, out_dir: Path = DIAGRAM_DIR) -> list[Path]:
    """Write <out_dir>/<name>.dot, and .svg when graphviz's `dot` is installed."""
    from drake_prioctl.builder import build_scenario
    from drake_prioctl.scenarios import load_scenario

    built = build_scenario(load_scenario(name))
    out_dir.mkdir(parents=True, exist_ok=True)
    dot = out_dir / f"{built.scenario.name}.dot"
    dot.write_text(stable_graphviz(built.diagram.GetGraphvizString(max_depth=2)))
    written = [dot]
    if shutil.which("dot"):
        svg = dot.with_suffix(".svg")
        subprocess.run(["dot", "-Tsvg", str(dot), "-o", str(svg)], check=True)
        written.append(svg)
    return written
