"""Check a scenario YAML document against its dataclass schema before yaml_load_typed reads it.

yaml_load_typed reports a wrong type without the field (`could not convert string to float`),
splits a string given for a list into its characters, lets the last of two duplicate keys win and
names an unknown key without saying where it is. This walks the YAML node tree (PyYAML, which
keeps line and column) beside the dataclasses and raises one ConfigError per problem, in one
line, with the full field path (`levels[0].tasks[1].kp`), the value, the line, and for unknown
keys the closest field name. It knows nothing of any one schema: the caller passes it.
"""

import dataclasses
import difflib
import typing

import yaml

from drake_prioctl.errors import ConfigError

_NULL = "tag:yaml.org,2002:null"
_BOOL = "tag:yaml.org,2002:bool"


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _join(path: str, key) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


def _describe(tp) -> str:
    """What a value of type `tp` looks like, for the error message."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return f"a mapping of {tp.__name__} fields"
    if origin is list:
        (item,) = typing.get_args(tp)
        if item is float:
            return "a list of numbers, e.g. [1.0] or [1.0, 2.0, 3.0]"
        return f"a list, each item {_describe(item)}"
    if origin is dict:
        return "a mapping"
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


class _Checker:
    def __init__(self, source: str, with_lines: bool):
        self.source = source
        self.with_lines = with_lines

    def where(self, node) -> str:
        if not self.with_lines or node is None:
            return self.source
        return f"{self.source}:{node.start_mark.line + 1}"

    def fail(self, node, path: str, value, expected: str):
        raise ConfigError(path or "the document", value, expected, where=self.where(node))

    def shown(self, node):
        """The value as written: a scalar's text, or what kind of node it is."""
        if isinstance(node, yaml.ScalarNode):
            return None if node.tag == _NULL else node.value
        return "a list" if isinstance(node, yaml.SequenceNode) else "a mapping"

    def check(self, node, tp, path: str) -> None:
        if isinstance(node, yaml.ScalarNode) and node.tag == _NULL:
            self.fail(node, path, None, _describe(tp) + " (null is not a value here)")
        origin = typing.get_origin(tp)
        if dataclasses.is_dataclass(tp):
            self.mapping(node, path, tp)
        elif origin is list:
            if not isinstance(node, yaml.SequenceNode):
                (item,) = typing.get_args(tp)
                one = isinstance(node, yaml.ScalarNode) and item in (float, int, str)
                hint = " (one value is written [value])" if one else ""
                self.fail(node, path, self.shown(node), _describe(tp) + hint)
            (item,) = typing.get_args(tp)
            for i, child in enumerate(node.value):
                self.check(child, item, _join(path, i))
        elif origin is dict:
            if not isinstance(node, yaml.MappingNode):
                self.fail(node, path, self.shown(node), _describe(tp))
            _, value_type = typing.get_args(tp)
            for key, child in self.pairs(node, path):
                self.check(child, value_type, _join(path, key))
        elif tp in (float, int, bool, str):
            self.scalar(node, tp, path)

    def pairs(self, node, path: str):
        """The (key, value node) pairs of a mapping; a key written twice is an error."""
        seen: dict[str, int] = {}
        for key_node, value_node in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else None
            if key is None:
                self.fail(key_node, path, self.shown(key_node), "a plain key")
            if key in seen:
                self.fail(
                    key_node,
                    _join(path, key),
                    key,
                    f"each key once (already given at line {seen[key]}; the last would win)",
                )
            seen[key] = key_node.start_mark.line + 1
            yield key, value_node

    def mapping(self, node, path: str, cls) -> None:
        if not isinstance(node, yaml.MappingNode):
            self.fail(node, path, self.shown(node), _describe(cls))
        hints = typing.get_type_hints(cls)
        names = [f.name for f in dataclasses.fields(cls)]
        for key, child in self.pairs(node, path):
            if key == "<<":  # a YAML merge key: the merged mappings hold fields of `cls` too
                merged = child.value if isinstance(child, yaml.SequenceNode) else [child]
                for source in merged:
                    self.mapping(source, path, cls)
                continue
            if key not in names:
                close = difflib.get_close_matches(key, names, n=1, cutoff=0.6)
                hint = f"did you mean {close[0]!r}? " if close else ""
                self.fail(
                    child,
                    _join(path, key),
                    key,
                    f"a field of {cls.__name__}: {hint}(one of {', '.join(names)})",
                )
            self.check(child, hints[key], _join(path, key))

    def scalar(self, node, tp, path: str) -> None:
        if not isinstance(node, yaml.ScalarNode):
            self.fail(node, path, self.shown(node), _describe(tp))
        text, plain = node.value, node.style is None
        if tp is str:
            return  # any scalar reads as text
        if tp is bool:
            if node.tag != _BOOL:
                self.fail(node, path, text, _describe(tp))
            return
        convert = float if tp is float else int
        if not plain or node.tag == _BOOL:
            self.fail(node, path, text, _describe(tp) + (" (unquoted)" if not plain else ""))
        try:
            convert(text.replace("_", ""))
        except ValueError:
            if tp is int or text.lower().lstrip("+-") not in (".inf", ".nan"):
                self.fail(node, path, text, _describe(tp))


def check_yaml(text: str, schema, *, source: str, with_lines: bool = True) -> None:
    """Raise a ConfigError (one line: source, line, full field path, value, expectation) if the
    YAML `text` is malformed or does not fit the dataclass `schema`.

    `source` names the document (a file path, or "--set"); `with_lines` adds the line numbers,
    which only a file has.
    """
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        at = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark else source
        context = f" {_one_line(e.context)}" if e.context else ""
        raise ConfigError(
            "YAML syntax", _one_line(e.problem or ""), f"well-formed YAML{context}", where=at
        ) from None
    except yaml.YAMLError as e:
        raise ConfigError("YAML syntax", _one_line(e), "well-formed YAML", where=source) from None
    if root is None:
        raise ConfigError("the document", "an empty file", _describe(schema), where=source)
    _Checker(source, with_lines).check(root, schema, "")
