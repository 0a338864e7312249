"""Override any field of a scenario by path: `observer.gain=50`, `pushes[0].force=[0,30,0]`.

Used by `drake-prioctl run --set` and by a scenario's `robot_variants` (`--robot iiwa14`). The
scenario is dumped to plain data, the paths are set there, and the result is loaded back with
`yaml_load_typed`, so every value is type-checked exactly as in a scenario file.
"""

import re

from pydrake.common.yaml import yaml_dump_typed, yaml_load, yaml_load_typed

from drake_prioctl.errors import ConfigError
from drake_prioctl.models import get_robot
from drake_prioctl.scenarios import Scenario
from drake_prioctl.schema_check import check_yaml

_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


def parse_path(path: str) -> list[str | int]:
    """'levels[0].tasks[1].kp' → ['levels', 0, 'tasks', 1, 'kp']."""
    tokens: list[str | int] = []
    pos = 0
    text = path.strip()
    while pos < len(text):
        if text[pos] == "." and tokens:
            pos += 1
        match = _TOKEN.match(text, pos)
        if match is None:
            raise ConfigError("--set", path, "a field path like observer.gain or pushes[0].force")
        name, index = match.groups()
        tokens.append(name if name is not None else int(index))
        pos = match.end()
    if not tokens or not isinstance(tokens[0], str):
        raise ConfigError("--set", path, "a field path like observer.gain or pushes[0].force")
    return tokens


def _set(data, tokens: list[str | int], value, path: str) -> None:
    node = data
    for depth, token in enumerate(tokens):
        last = depth == len(tokens) - 1
        where = path if last else _render(tokens[: depth + 1])
        if isinstance(token, int):
            if not isinstance(node, list):
                raise ConfigError("--set", path, f"{_render(tokens[:depth])} is not a list")
            if not 0 <= token < len(node):
                raise ConfigError(
                    "--set",
                    path,
                    f"an index below {len(node)} ({_render(tokens[:depth])} has "
                    f"{len(node)} entries)",
                )
        else:
            if not isinstance(node, dict) or token not in node:
                fields = sorted(node) if isinstance(node, dict) else []
                parent = _render(tokens[:depth]) or "the scenario"
                raise ConfigError("--set", where, f"a field of {parent}: one of {fields}")
        if last:
            node[token] = value
        else:
            node = node[token]


def _render(tokens: list[str | int]) -> str:
    out = ""
    for t in tokens:
        out += f"[{t}]" if isinstance(t, int) else (f".{t}" if out else t)
    return out


def parse_assignment(text: str) -> tuple[str, object]:
    """'observer.gain=50' → ('observer.gain', 50); the value is read as YAML."""
    if "=" not in text:
        raise ConfigError("--set", text, "PATH=VALUE, e.g. observer.gain=50")
    path, raw = text.split("=", 1)
    return path.strip(), parse_value(raw, path.strip())


def parse_value(raw: str, path: str):
    """A YAML scalar or flow sequence/map, e.g. 50, true, iiwa14, [0, 30, 0]."""
    try:
        return yaml_load(data=f"v: {raw.strip()}")["v"]
    except Exception as e:
        raise ConfigError(path, raw, f"a YAML value ({e})") from e


def apply_overrides(scenario, assignments: list[tuple[str, object]]):
    """A new scenario with each (path, value) set; the caller's scenario is unchanged."""
    if not assignments:
        return scenario
    data = yaml_load(data=yaml_dump_typed(scenario))
    for path, value in assignments:
        _set(data, parse_path(path), value, path)
    text = _dump(data)
    check_yaml(text, Scenario, source="--set", with_lines=False)
    try:
        return yaml_load_typed(schema=Scenario, data=text)
    except Exception as e:  # a value of the wrong type
        paths = ", ".join(p for p, _ in assignments)
        raise ConfigError(
            f"--set {paths}", [v for _, v in assignments], f"values of the field's type: {e}"
        ) from e


def _dump(data) -> str:
    from pydrake.common.yaml import yaml_dump

    return yaml_dump(data)


def for_robot(scenario: Scenario, robot: str | None) -> Scenario:
    """The scenario mapped to `robot` by its `robot_variants` (a copy; None: unchanged)."""
    if robot is None or robot == scenario.robot:
        return scenario
    get_robot(robot)
    if robot not in scenario.robot_variants:
        mapped = [scenario.robot, *sorted(scenario.robot_variants)]
        raise ConfigError(
            "--robot", robot, f"a robot this scenario maps: one of {mapped} (robot_variants)"
        )
    assignments = [("robot", robot)] + [
        (path, parse_value(text, path)) for path, text in scenario.robot_variants[robot].items()
    ]
    return apply_overrides(scenario, assignments)
