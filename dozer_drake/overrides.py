"""Scenario fields by their dotted paths (`nmpc.q_weight`, `plant.arm.mass_kg`): checking a
path against the schema, and setting values in a scenario's YAML data before it is loaded.

Used by `dozer-drake run --set PATH=VALUE` and by the key check of every scenario file, so
that an override or a misspelt key is refused with its section and the closest valid key,
and a value is validated exactly like one written in the file (the overrides are loaded by
Drake's YAML loader onto the scenario, `scenario.load_scenario`).
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing



def schema_fields(schema) -> dict[str, object] | None:
    """The fields of a dataclass or a pydrake bound struct (`__fields__`) and their types;
    None for a leaf type. An optional section (`MachineParams | None`) is its dataclass."""
    args = [a for a in typing.get_args(schema) if a is not type(None)]
    if isinstance(schema, types.UnionType | type(typing.Optional[int])) and len(args) == 1:
        schema = args[0]
    if dataclasses.is_dataclass(schema):
        return typing.get_type_hints(schema)
    fields = getattr(schema, "__fields__", None)
    if isinstance(fields, tuple) and all(hasattr(f, "name") for f in fields):
        return {f.name: f.type for f in fields}
    return None


def _unknown_key(section: str, key: str, fields,
                 top: str = "the scenario's top level") -> ValueError:
    close = difflib.get_close_matches(key, list(fields), n=1, cutoff=0.5)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    where = f"section {section!r}" if section else top
    return ValueError(f"unknown key {key!r} in {where}{hint} (valid keys: "
                      f"{', '.join(sorted(fields))})")


def check_keys(schema, data, section: str = "", top: str = "the scenario's top level") -> None:
    """Raises ValueError for the first key of `data` (YAML mapping) that `schema` does not
    have, naming its section (or `top`) and the closest valid key."""
    fields = schema_fields(schema)
    if fields is None or not isinstance(data, dict):
        return
    for key, value in data.items():
        if key not in fields:
            raise _unknown_key(section, str(key), fields, top)
        check_keys(fields[key], value, f"{section}.{key}" if section else key, top)


def _entry(path: str) -> tuple[str, str | None]:
    """'model_error[valve.deadband]' -> ('model_error', 'valve.deadband'): an entry of a
    mapping field, by its key (which may hold dots); a plain path -> (path, None)."""
    if path.endswith("]") and "[" in path:
        head, _, key = path[:-1].partition("[")
        if key:
            return head, key
    return path, None


def field_type(schema, path: str):
    """The type of the field at a dotted path (or of an entry of a mapping field,
    `model_error[valve.deadband]`); ValueError naming the bad part if there is none."""
    path, entry = _entry(path)
    current = _path_type(schema, path)
    if entry is None:
        return current
    if typing.get_origin(current) is not dict:
        raise ValueError(f"{path!r} is not a mapping: {path}[{entry}] names no entry")
    return typing.get_args(current)[1]


def _path_type(schema, path: str):
    current, done = schema, []
    for key in path.split("."):
        fields = schema_fields(current)
        if fields is None:
            raise ValueError(f"{'.'.join(done)!r} is a value, not a section: {path!r} has no "
                             "field there")
        if key not in fields:
            raise _unknown_key(".".join(done), key, fields)
        current = fields[key]
        done.append(key)
    return current


def field_value(data, path: str):
    """The value at a dotted path of a loaded scenario (or any nested dataclass). An unset
    `model` of a scenario reads as the parameters the controller uses (`model_params()`: the
    plant's, with any model_error). An entry of a mapping field that is not set reads as None."""
    path, entry = _entry(path)
    for key in path.split("."):
        value = getattr(data, key)
        if value is None and key == "model" and hasattr(data, "model_params"):
            value = data.model_params()
        data = value
    return data if entry is None else data.get(entry)


def parse_assignment(text: str) -> tuple[str, str]:
    """'PATH=VALUE' -> (PATH, VALUE), the value kept as YAML text (read by Drake's YAML
    loader, like a value in a scenario file)."""
    path, equals, value = text.partition("=")
    if not equals or not path.strip() or not value.strip():
        raise ValueError(f"--set {text!r}: expected PATH=VALUE, e.g. nmpc.q_weight=20")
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


def overrides_yaml(schema, overrides: dict[str, object]) -> str:
    """The overrides as one YAML document of nested sections, each dotted path checked
    against `schema` first. Values are YAML source text or Python numbers, booleans and
    lists. Loaded with the scenario as defaults, it changes just those fields."""
    tree: dict = {}
    for path, value in overrides.items():
        section = schema_fields(field_type(schema, path))
        if section is not None:
            raise ValueError(f"override {path!r} names a section, not a field: set one of its "
                             f"fields ({', '.join(sorted(section))})")
        head, entry = _entry(path)
        *sections, leaf = head.split(".")
        if entry is not None:  # the mapping's entry: a nested key that may hold dots
            sections, leaf = [*sections, leaf], entry
        node = tree
        for key in sections:
            node = node.setdefault(key, {})
            if not isinstance(node, dict):
                raise ValueError(f"override {path!r} conflicts with another one")
        node[leaf] = _yaml_text(value)

    def lines(node: dict, indent: int) -> list[str]:
        out = []
        for key, value in node.items():
            if isinstance(value, dict):
                out += [" " * indent + f"{key}:"] + lines(value, indent + 2)
            else:
                out.append(" " * indent + f"{key}: {value}")
        return out

    return "\n".join(lines(tree, 0)) + "\n"
