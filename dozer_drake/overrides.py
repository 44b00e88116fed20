"""Scenario fields by their dotted paths (`nmpc.problem.q_weight`, `plant.arm.mass_kg`):
checking a path against the schema, and setting values in a scenario's YAML data before it is
loaded.

Used by `dozer-drake run --set PATH=VALUE`, by the studies and by the key check of every
scenario file, so that an override or a misspelt key is refused with its section and the
closest valid key, and a value is validated exactly like one written in the file (the overrides
are loaded by Drake's YAML loader onto the scenario, `dozer_drake.loading.with_overrides`).

A choice among variants (a typed `Union` of dataclasses, such as `nmpc.solver`) is written in
YAML with the variant's tag (`!Rti {iterations: 2}`; untagged: the first variant). A path may
go through it (`nmpc.solver.iterations`): on a loaded scenario to a field of its current
variant, against the bare schema to the first variant that has the field. As a value it is
YAML text with its tag (`nmpc.solver='!Rti {}'`).
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing

import yaml


class Tagged(dict):
    """A YAML mapping written with a tag (`!Rti {...}`): its items and `tag` ("Rti")."""

    def __init__(self, tag: str, items=()):
        super().__init__(items)
        self.tag = tag


class _TagLoader(yaml.SafeLoader):
    """PyYAML's safe loader that reads any `!Tag` node (as Drake's loader does for variants):
    a mapping or an empty node as a `Tagged` mapping, a scalar or a sequence as its value."""


def _construct_tagged(loader, suffix, node):
    if isinstance(node, yaml.MappingNode):
        return Tagged(suffix, loader.construct_mapping(node, deep=True))
    if isinstance(node, yaml.ScalarNode) and node.value == "":
        return Tagged(suffix)
    if isinstance(node, yaml.SequenceNode):
        return loader.construct_sequence(node, deep=True)
    return loader.construct_scalar(node)


_TagLoader.add_multi_constructor("!", _construct_tagged)


def read_yaml(text: str):
    """The YAML text as Python data, a tagged mapping as `Tagged` (raises yaml.YAMLError)."""
    return yaml.load(text, Loader=_TagLoader)  # noqa: S506 - a SafeLoader subclass


def variants(schema) -> tuple[type, ...] | None:
    """The alternatives of a choice among dataclasses (`Union[Snopt, Rti, ...]`), else None."""
    args = [a for a in typing.get_args(schema) if a is not type(None)]
    if (typing.get_origin(schema) in (typing.Union, types.UnionType) and len(args) > 1
            and all(dataclasses.is_dataclass(a) for a in args)):
        return tuple(args)
    return None


def schema_fields(schema) -> dict[str, object] | None:
    """The fields of a dataclass or a pydrake bound struct (`__fields__`) and their types;
    None for a leaf type (a choice among variants is a leaf: its value is tagged YAML). An
    optional section (`MachineParams | None`) is its dataclass."""
    args = [a for a in typing.get_args(schema) if a is not type(None)]
    if isinstance(schema, types.UnionType | type(typing.Optional[int])) and len(args) == 1:
        schema = args[0]
    if dataclasses.is_dataclass(schema):
        return typing.get_type_hints(schema)
    fields = getattr(schema, "__fields__", None)
    if isinstance(fields, tuple) and all(hasattr(f, "name") for f in fields):
        return {f.name: f.type for f in fields}
    return None


def _tags(alternatives) -> str:
    return ", ".join(f"!{a.__name__}" for a in alternatives)


def _unknown_key(section: str, key: str, fields, top: str = "the scenario's top level",
                 variant: type | None = None, alternatives=()) -> ValueError:
    close = difflib.get_close_matches(key, list(fields), n=1, cutoff=0.5)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    where = f"section {section!r}" if section else top
    if variant is not None:
        where += f" (!{variant.__name__})"
        owners = [a for a in alternatives if key in schema_fields(a)]
        if owners:
            hint = f"; it is a field of {_tags(owners)}, not of !{variant.__name__}"
    return ValueError(f"unknown key {key!r} in {where}{hint} (valid keys: "
                      f"{', '.join(sorted(fields))})")


def chosen_variant(alternatives: tuple[type, ...], data, section: str) -> type:
    """The alternative a YAML value names by its tag (untagged: the first); ValueError for an
    unknown tag or a value that is no mapping."""
    if not isinstance(data, dict):
        raise ValueError(f"{section} = {data!r} is invalid: accepted a mapping tagged with its "
                         f"variant ({_tags(alternatives)}), e.g. !{alternatives[-1].__name__} {{}}")
    tag = getattr(data, "tag", None)
    if tag is None:
        return alternatives[0]
    for alternative in alternatives:
        if alternative.__name__ == tag:
            return alternative
    raise ValueError(f"{section} = !{tag} is invalid: accepted {_tags(alternatives)}")


def check_keys(schema, data, section: str = "", top: str = "the scenario's top level") -> None:
    """Raises ValueError for the first key of `data` (YAML mapping, `read_yaml`) that `schema`
    does not have, naming its section (or `top`) and the closest valid key. A variant's value
    is checked against the variant its tag names."""
    alternatives = variants(schema)
    variant = None
    if alternatives is not None:
        schema = variant = chosen_variant(alternatives, data, section)
    fields = schema_fields(schema)
    if fields is None or not isinstance(data, dict):
        return
    for key, value in data.items():
        if key not in fields:
            raise _unknown_key(section, str(key), fields, top, variant, alternatives or ())
        check_keys(fields[key], value, f"{section}.{key}" if section else key, top)


def _entry(path: str) -> tuple[str, str | None]:
    """'model_error[valve.deadband]' -> ('model_error', 'valve.deadband'): an entry of a
    mapping field, by its key (which may hold dots); a plain path -> (path, None)."""
    if path.endswith("]") and "[" in path:
        head, _, key = path[:-1].partition("[")
        if key:
            return head, key
    return path, None


def field_type(schema, path: str, base=None):
    """The type of the field at a dotted path (or of an entry of a mapping field,
    `model_error[valve.deadband]`); ValueError naming the bad part if there is none. Through
    a choice among variants the path goes to `base`'s current variant if a loaded object is
    given, else to the first variant that has the field."""
    path, entry = _entry(path)
    current = _walk(schema, path, base)[-1][1]
    if entry is None:
        return current
    if typing.get_origin(current) is not dict:
        raise ValueError(f"{path!r} is not a mapping: {path}[{entry}] names no entry")
    return typing.get_args(current)[1]


def _walk(schema, path: str, base=None) -> list[tuple[str, object, type | None]]:
    """(key, its type, the variant it lies in or None) for each key of a dotted path."""
    current, done, steps = schema, [], []
    for key in path.split("."):
        alternatives, variant = variants(current), None
        if alternatives is not None:
            section = ".".join(done)
            if base is not None and type(base) in alternatives:
                variant = type(base)
                if key not in schema_fields(variant):
                    raise _unknown_key(section, key, schema_fields(variant), variant=variant,
                                       alternatives=alternatives)
            else:
                owners = [a for a in alternatives if key in schema_fields(a)]
                if not owners:
                    merged = {k for a in alternatives for k in schema_fields(a)}
                    raise _unknown_key(section, key, merged)
                variant = owners[0]
            current = variant
        fields = schema_fields(current)
        if fields is None:
            raise ValueError(f"{'.'.join(done)!r} is a value, not a section: {path!r} has no "
                             "field there")
        if key not in fields:
            raise _unknown_key(".".join(done), key, fields)
        steps.append((key, fields[key], variant))
        current = fields[key]
        base = getattr(base, key, None) if base is not None else None
        done.append(key)
    return steps


def field_value(data, path: str):
    """The value at a dotted path of a loaded scenario (or any nested dataclass). An unset
    `model` of a scenario reads as its `plant` (the model follows the plant; a model_error
    applies on top of whatever is set). An entry of a mapping field that is not set reads as
    None."""
    path, entry = _entry(path)
    for key in path.split("."):
        value = getattr(data, key)
        if value is None and key == "model" and hasattr(data, "plant"):
            value = data.plant
        data = value
    return data if entry is None else data.get(entry)


def parse_assignment(text: str) -> tuple[str, str]:
    """'PATH=VALUE' -> (PATH, VALUE), the value kept as YAML text (read by Drake's YAML
    loader, like a value in a scenario file)."""
    path, equals, value = text.partition("=")
    if not equals or not path.strip() or not value.strip():
        raise ValueError(f"--set {text!r}: expected PATH=VALUE, e.g. nmpc.problem.q_weight=20")
    return path.strip(), value.strip()


def _yaml_text(value) -> str:
    """A value as YAML flow text: strings as they are (YAML source), numbers exactly
    (repr), lists and booleans in flow style."""
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(float(value)) if isinstance(value, float) else str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml_text(v) for v in value) + "]"
    raise ValueError(f"cannot write {value!r} as a scenario value")


def overrides_yaml(schema, overrides: dict[str, object], base=None) -> str:
    """The overrides as one YAML document of nested sections, each dotted path checked
    against `schema` first (and through a variant, against `base`'s current one: the section
    gets its tag, so that Drake's loader sets the field on it). Values are YAML source text or
    Python numbers, booleans and lists. Loaded with the scenario as defaults, it changes just
    those fields."""
    tree: dict = {}
    for path, value in overrides.items():
        head, entry = _entry(path)
        steps = _walk(schema, head, base)
        kind = steps[-1][1]
        if entry is None and schema_fields(kind) is not None:
            raise ValueError(f"override {path!r} names a section, not a field: set one of its "
                             f"fields ({', '.join(sorted(schema_fields(kind)))})")
        field_type(schema, path, base)  # the entry's mapping
        *sections, leaf = [key for key, _, _ in steps]
        tags = [variant for _, _, variant in steps[1:]] + [None]
        if entry is not None:  # the mapping's entry: a nested key that may hold dots
            sections, leaf = [*sections, leaf], entry
            tags = [*tags[:-1], None, None]
        node = tree
        for key, tag in zip(sections, tags, strict=False):
            node = node.setdefault(key, Tagged(tag.__name__) if tag else {})
            if not isinstance(node, dict) or getattr(node, "tag", None) != (
                    tag.__name__ if tag else None):
                raise ValueError(f"override {path!r} conflicts with another one")
        node[leaf] = _yaml_text(value)

    def lines(node: dict, indent: int) -> list[str]:
        out = []
        for key, value in node.items():
            if isinstance(value, dict):
                tag = f" !{value.tag}" if isinstance(value, Tagged) else ""
                out += [" " * indent + f"{key}:{tag}"] + lines(value, indent + 2)
            else:
                out.append(" " * indent + f"{key}: {value}")
        return out

    return "\n".join(lines(tree, 0)) + "\n"


def wrong_type(schema, data, path: str = "") -> str | None:
    """The first field of `data` (YAML data, `read_yaml`) whose value does not fit the
    dataclass `schema`'s type, as a message naming it (Drake's YAML loader's own message does
    not name the field); None if none is found."""
    alternatives = variants(schema)
    if alternatives is not None:  # a variant's fields are named by its class (Rti.iterations)
        try:
            schema = chosen_variant(alternatives, data, path)
        except ValueError as error:
            return str(error)
        path = schema.__name__
    if not (dataclasses.is_dataclass(schema) and isinstance(data, dict)):
        return None
    hints = typing.get_type_hints(schema)
    for name, value in data.items():
        hint = hints.get(name)
        where = f"{path}.{name}" if path else f"{schema.__name__}.{name}"
        if hint is None:
            continue
        if dataclasses.is_dataclass(hint):
            found = wrong_type(hint, value, hint.__name__)
        elif variants(hint) is not None:
            found = wrong_type(hint, value, where)
        elif hint is float:
            found = None if isinstance(value, (int, float)) and not isinstance(value, bool) \
                else f"{where} = {value!r} has the wrong type: accepted a number"
        elif hint is int or hint is bool or hint is str:
            found = None if type(value) is hint else \
                f"{where} = {value!r} has the wrong type: accepted {hint.__name__}"
        elif typing.get_origin(hint) is list:
            ok = isinstance(value, list) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            found = None if ok else f"{where} = {value!r} has the wrong type: accepted a list " \
                "of numbers"
        else:
            found = None
        if found:
            return found
    return None
