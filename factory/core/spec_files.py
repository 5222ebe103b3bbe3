"""Reading spec files (job and training specs): a safe YAML loader that refuses duplicate keys, non-UTF-8 text and
alias bombs, ``--set key.path=value`` overrides, and :class:`SpecError`, whose lines name each field path, the
value and what is allowed."""

from __future__ import annotations

import copy
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml  # type: ignore[import-untyped]  # PyYAML ships no types; types-PyYAML is not a dependency
from pydantic import BaseModel, ValidationError

from factory.core.errors import BadInput
from factory.core.hashing import canonical_json, sha256_hex


class SpecError(BadInput, ValueError):
    """A job spec that cannot be used. ``problems`` holds one line per fault; ``str()`` names the source."""

    def __init__(self, source: str, problems: list[str], kind: str = "job spec"):
        self.source = source
        self.problems = problems
        lines = "\n".join(f"  - {p}" for p in problems)
        super().__init__(f"invalid {kind} {source}: {len(problems)} problem(s)\n{lines}")


# A spec of 1,500 objects is a few hundred nodes; this is far above any real spec and far below a YAML bomb.
MAX_YAML_NODES = 100_000
MAX_VALUE_CHARS = 200  # of an offending value quoted in an error message


def _shown(value: Any) -> str:
    """``repr(value)``, cut to :data:`MAX_VALUE_CHARS` characters."""
    text = repr(value)
    return text if len(text) <= MAX_VALUE_CHARS else f"{text[:MAX_VALUE_CHARS]}… ({len(text):,} characters)"


class _UniqueKeySafeLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses duplicate mapping keys instead of silently keeping the last one."""


def _construct_mapping(loader: _UniqueKeySafeLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeySafeLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
# PyYAML follows YAML 1.1, where a float with an exponent needs a dot and a signed exponent: `1e-10` and `1.0e9`
# would be strings (and refused by the strict number fields). Read every exponent form as a float, as YAML 1.2 and
# JSON do.
_UniqueKeySafeLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _field_path(loc: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in loc) or "(top level)"


def _allowed_keys(model: type[BaseModel], loc: tuple[Any, ...]) -> list[str]:
    """The keys a section accepts, following ``loc`` (the path of the offending key) down the models."""
    for part in loc[:-1]:
        field = model.model_fields.get(str(part))
        annotation = field.annotation if field else None
        if not (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
            return []
        model = annotation
    return sorted(model.model_fields)


def describe_errors(exc: ValidationError, model: type[BaseModel]) -> list[str]:
    """One readable line per pydantic error: field path, offending value, what is allowed (keys of ``model``, the
    spec's model)."""
    problems = []
    for err in exc.errors(include_url=False):
        loc = tuple(err["loc"])
        path = _field_path(loc)
        value = err.get("input")
        if err["type"] == "extra_forbidden":
            allowed = ", ".join(_allowed_keys(model, loc))
            problems.append(f"{path}: unknown key (value {_shown(value)}); allowed keys here: {allowed}")
            continue
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "missing":
            problems.append(f"{path}: required field is missing")
        elif isinstance(value, dict) and err["type"] == "value_error":
            # Model-level check: the message names the fields involved.
            problems.append(f"{path}: {msg}")
        else:
            problems.append(f"{path}: {msg} (got {_shown(value)})")
    return problems


def _expanded_size(root: yaml.Node, limit: int) -> int:
    """Nodes of the document with every alias expanded, counted without expanding (each node's size once), stopping
    past ``limit``: anchors nested k deep can stand for 2^k nodes in a file of a few hundred bytes."""
    sizes: dict[int, int] = {}
    visiting: set[int] = set()  # nodes whose children are being counted: meeting one again is a recursive alias
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, children_done = stack.pop()
        if id(node) in sizes:
            continue
        if isinstance(node, yaml.ScalarNode):
            sizes[id(node)] = 1
            continue
        parts = [n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode) else list(node.value)
        if not children_done:
            if id(node) in visiting:
                return limit + 1  # a structure that contains itself expands without end
            visiting.add(id(node))
            stack.append((node, True))
            stack.extend((child, False) for child in parts if id(child) not in sizes)
            continue
        visiting.discard(id(node))
        sizes[id(node)] = min(1 + sum(sizes.get(id(child), 1) for child in parts), limit + 1)
    return sizes[id(root)]


def read_yaml(path: str | Path, kind: str = "job spec") -> Any:
    """A YAML file read with a safe loader that refuses duplicate keys, non-UTF-8 text and documents that expand
    (through aliases) past :data:`MAX_YAML_NODES` nodes; raise :class:`SpecError` on any fault."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise SpecError(str(path), [f"cannot read the file: {exc.strerror or exc}"], kind) from None
    except UnicodeDecodeError as exc:
        where = f"byte 0x{exc.object[exc.start]:02x} at offset {exc.start}"
        raise SpecError(str(path), [f"not UTF-8 text ({where}); save the file as UTF-8"], kind) from None
    loader = _UniqueKeySafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        size = _expanded_size(node, MAX_YAML_NODES)
        if size > MAX_YAML_NODES:
            raise SpecError(
                str(path),
                [f"the document expands to more than {MAX_YAML_NODES:,} nodes (nested YAML aliases?); refused"],
                kind,
            )
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        raise SpecError(str(path), [f"not valid YAML: {exc}"], kind) from None
    finally:
        loader.dispose()


def apply_overrides(data: Any, overrides: Sequence[str], source: str, kind: str = "job spec") -> Any:
    """``data`` (a parsed spec) with each ``key.path=value`` of ``overrides`` set, in order: the value read as a
    YAML scalar or flow collection with the spec files' loader (``camera.images_per_stable_pose=10``,
    ``objects.families=[can, mug]``, ``storage.uri=null``), sections created where the spec has none. The result
    is validated like a file by the caller, so an unknown key or a bad value is refused naming the field; a
    malformed override raises :class:`SpecError` naming it."""
    if not overrides:
        return data
    out = copy.deepcopy(data) if isinstance(data, dict) else {}
    problems = []
    for item in overrides:
        key, sep, text = item.partition("=")
        parts = key.strip().split(".")
        if not sep or not all(parts):
            problems.append(f"--set {item!r}: expected key.path=value (e.g. camera.images_per_stable_pose=10)")
            continue
        try:
            value = yaml.load(text, Loader=_UniqueKeySafeLoader)  # noqa: S506 - a safe loader (no Python objects)
        except yaml.YAMLError as exc:
            problems.append(f"--set {item!r}: the value is not valid YAML ({exc})")
            continue
        node = out
        for i, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                problems.append(f"--set {item!r}: {'.'.join(parts[: i + 1])} is a value, not a section")
                break
            node = child
        else:
            node[parts[-1]] = value
    if problems:
        raise SpecError(source, problems, kind)
    return out


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: d}


def spec_differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """Dotted paths whose values differ between two resolved configs (job or training), as 'path: old → new'."""
    a, b = _flatten(old), _flatten(new)
    return [f"{k}: {_named(a.get(k))} → {_named(b.get(k))}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def _named(value: Any) -> str:
    """A value as a difference shows it: longer ones (a gripper's hull points) by size and digest, which tells two
    apart where their first characters would not."""
    text = repr(value)
    if len(text) <= MAX_VALUE_CHARS:
        return text
    digest = sha256_hex(canonical_json(value))[:12]
    size = f"{len(value)} items" if isinstance(value, list | tuple | dict) else f"{len(text)} characters"
    return f"<{size}, sha256 {digest}…>"
