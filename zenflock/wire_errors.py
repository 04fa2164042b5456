"""msgspec's verdict on a document, worded the way zenflock has always worded it.

msgspec decides what is valid (`zenflock.messages` and the scenario files of
`zenflock.config` decode with it); its ValidationError says what was expected and where,
as a JSON path ("Expected `int` <= 254 - at `$.uav_id`"). `schema_error` turns that into
a SchemaError whose `field` is zenflock's dotted path ("uav[2].h_m", "cov_diag[3]",
"neighbour_ages_s.7": dict keys by name, where msgspec only says `[...]`) and whose reason
names the offending value ("255 is above the maximum 254", "expected a number, got string
'600'", "unknown field 'gama0' in [vertical] (did you mean 'gamma0'?)"). It looks the
value up in the parsed document and the expected type up in the declared types; it never
judges validity itself. `find_bad_value` finds what JSON cannot carry (NaN, infinities,
lone surrogates) in a parsed document or a struct.
"""

import difflib
import math
import re
import types
import typing
from typing import Annotated, Any, Literal, Union

import msgspec
from msgspec import Struct

from zenflock.errors import SchemaError

PAYLOAD = "<payload>"

MISSING: Any = object()  # no value at that path
_AT_KEY = re.compile(r"(.*) - at `key` in `(\$.*)`", re.S)
_AT = re.compile(r"(.*) - at `(\$.*)`", re.S)
_SEGMENT = re.compile(r"\.([^.\[]+)|\[(\d+|\.\.\.)\]")
_BOUND = re.compile(r"Expected `\w+` (>=|<=|>|<) (\S+)")
_MISSING_FIELD = re.compile(r"Object missing required field `(.*)`")
_UNKNOWN_FIELD = re.compile(r"Object contains unknown field `(.*)`")


def kind_of(v: Any) -> str:
    """How a value reads in an error message."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return f"boolean {'true' if v else 'false'}"
    if isinstance(v, int):
        return "integer" if abs(v) > 10**15 else f"integer {v}"
    if isinstance(v, float):
        return f"number {v!r}"
    if isinstance(v, str):
        text = v if len(v) <= 40 else v[:37] + "..."
        return f"string {text!r}"
    if isinstance(v, list | tuple):
        return "array"
    if isinstance(v, dict):
        return "object"
    return type(v).__name__


def _num(x: Any) -> str:
    """200.0 -> '200', 0.25 -> '0.25' (bounds and values in messages)."""
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


def _path_str(segments: list[str | int]) -> str:
    out = ""
    for seg in segments:
        out += f"[{seg}]" if isinstance(seg, int) else (f".{seg}" if out else seg)
    return out


def _strip(tp: Any) -> Any:
    """The type without Annotated metadata and without the None of `X | None` (nor the
    UnsetType of an optional file field)."""
    while True:
        if typing.get_origin(tp) is Annotated:
            tp = typing.get_args(tp)[0]
            continue
        if typing.get_origin(tp) in (Union, types.UnionType):
            rest = [a for a in typing.get_args(tp) if a is not type(None) and a is not msgspec.UnsetType]
            if len(rest) == 1:
                tp = rest[0]
                continue
        return tp


def _fields(tp: Any, value: Any = None) -> dict[str, Any]:
    """Member name -> type of a Struct type (of the member of a tagged union that `value`
    names), else {}."""
    tp = _strip(tp)
    if typing.get_origin(tp) in (Union, types.UnionType):
        members = [a for a in typing.get_args(tp) if isinstance(a, type) and issubclass(a, Struct)]
        tags = {m.__struct_config__.tag_field: m for m in members if m.__struct_config__.tag_field}
        if len(tags) == 1:
            (tag_field,) = tags
            by_tag = {m.__struct_config__.tag: m for m in members}
            tag = value.get(tag_field) if isinstance(value, dict) else None
            chosen = by_tag.get(tag) if isinstance(tag, str) else None
            if chosen is None:
                return {tag_field: Literal[tuple(by_tag)]}  # type: ignore[misc]
            tp = chosen
    if isinstance(tp, type) and issubclass(tp, Struct):
        out = {f.encode_name: f.type for f in msgspec.structs.fields(tp)}
        cfg = tp.__struct_config__
        if cfg.tag_field:
            out[cfg.tag_field] = Literal[cfg.tag]  # type: ignore[valid-type]
        return out
    return {}


def _element(tp: Any, index: int | None) -> Any:
    tp = _strip(tp)
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (tuple, list) and args:
        if (len(args) == 2 and args[1] is Ellipsis) or typing.get_origin(tp) is list:
            return args[0]
        return args[index] if index is not None and index < len(args) else args[0]
    if typing.get_origin(tp) is dict and args:
        return args[1]
    return Any


def _what(tp: Any) -> str:
    """What a type expects, in words."""
    tp = _strip(tp)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "a boolean"
    if tp is str:
        return "a string"
    if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
        return f"an array of {len(args)}"
    if origin in (tuple, list):
        return "an array"
    if origin is dict or _fields(tp):
        return "an object"
    return "a valid value"


def _key_ok(key: str, key_type: Any) -> bool:
    try:
        msgspec.json.decode(msgspec.json.encode({key: 0}), type=dict[_strip(key_type), int])
    except msgspec.ValidationError:
        return False
    return True


def _value_ok(value: Any, tp: Any) -> bool:
    try:
        msgspec.json.decode(msgspec.json.encode(value), type=tp)
    except (msgspec.ValidationError, msgspec.DecodeError, TypeError):
        return False
    return True


def schema_error(text: str, obj: Any, root_type: Any, *, root: str = "",
                  schema: str | None = None) -> SchemaError:
    """The SchemaError for msgspec's ValidationError `text` on the parsed document `obj`
    of type `root_type`: the dotted field path (prefixed by `root`, the document's own
    path in a larger one) and the reason, naming the offending value."""
    at_key = _AT_KEY.fullmatch(text)
    m = at_key or _AT.fullmatch(text)
    reason, path = (m[1], m[2]) if m else (text, "$")
    segments: list[str | int] = [root] if root else []
    value, tp = obj, root_type
    for name, idx in _SEGMENT.findall(path[1:]):
        if name:
            segments.append(name)
            tp = _fields(tp, value).get(name, Any)
            value = value.get(name, MISSING) if isinstance(value, dict) else MISSING
        elif idx == "...":  # a dict value: find which one msgspec refused
            vtype = _element(tp, None)
            bad = next((k for k, v in value.items() if not _value_ok(v, vtype)), None) \
                if isinstance(value, dict) else None
            if bad is None:
                value = MISSING
            else:
                segments.append(str(bad))
                value = value[bad]
            tp = vtype
        else:
            i = int(idx)
            segments.append(i)
            tp = _element(tp, i)
            value = value[i] if isinstance(value, list) and i < len(value) else MISSING
    if at_key and isinstance(value, dict):
        key_type = typing.get_args(_strip(tp))[0] if typing.get_args(_strip(tp)) else str
        bad_key = next((k for k in value if not _key_ok(k, key_type)), None)
        if bad_key is not None:
            return SchemaError(_path_str([*segments, str(bad_key)]), f"key {bad_key!r} is not an integer",
                               schema=schema)
    if (mm := _MISSING_FIELD.fullmatch(reason)) is not None:
        return SchemaError(_path_str([*segments, mm[1]]), "missing required field", schema=schema)
    if (mm := _UNKNOWN_FIELD.fullmatch(reason)) is not None:
        key, parent = mm[1], _path_str(segments)
        near = difflib.get_close_matches(key, sorted(_fields(tp, value)), n=1, cutoff=0.6)
        where = f" in [{parent}]" if parent else " at the top level"
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        return SchemaError(_path_str([*segments, key]), f"unknown field {key!r}{where}{hint}", schema=schema)
    field = _path_str(segments) or PAYLOAD
    if segments == ["schema"] or (root and segments == [root, "schema"]):
        if reason.startswith("Invalid value"):
            return SchemaError(field, f"unknown schema {str(value)[:60]!r}", schema=schema)
        return SchemaError(field, f"expected a string, got {kind_of(value)}", schema=schema)
    return SchemaError(field, _reason(reason, value, tp, top=not segments), schema=schema)


def _reason(text: str, value: Any, tp: Any, *, top: bool) -> str:
    if value is MISSING:
        return text[:1].lower() + text[1:]
    if top and text.startswith("Expected `object`"):
        return f"expected a JSON object, got {kind_of(value)}"
    if (m := _BOUND.fullmatch(text)) is not None:
        bound = int(m[2]) if m[2].lstrip("-").isdigit() else float(m[2])
        side = "below the minimum" if m[1] in (">=", ">") else "above the maximum"
        return f"{_num(value)} is {side} {_num(bound)}"
    if (m := re.fullmatch(r"Expected `array` of length (\d+)", text)) is not None and isinstance(value, list):
        return f"expected an array of {m[1]}, got {len(value)} element(s)"
    if text.startswith(("Invalid enum value", "Invalid value")) and typing.get_origin(_strip(tp)) is Literal:
        return f"{value!r} is not one of " + ", ".join(repr(a) for a in typing.get_args(_strip(tp)))
    if text == "Number out of range":
        if isinstance(value, float) and not math.isfinite(value):
            return f"non-finite number {value!r} is not allowed"
        return "number out of range"
    if (m := re.fullmatch(r"Expected `str` matching regex '(.*)'", text)) is not None and isinstance(value, str):
        return f"{value[:60]!r} does not match {m[1]}"
    if text.startswith("Expected `"):
        return f"expected {_what(tp)}, got {kind_of(value)}"
    return text[:1].lower() + text[1:]


def find_bad_value(v: Any, *, json_types: bool = False) -> tuple[str, str] | None:
    """(dotted path, reason) of the first non-finite number or lone-surrogate string
    inside a parsed document or a struct (with `json_types`, also of the first value
    that is not exactly a JSON type, such as a numpy float), else None."""
    bad = _find_bad_value(v, [], json_types)
    return None if bad is None else (_path_str(bad[0]), bad[1])


_JSON_SCALARS = (bool, int, type(None))


def _find_bad_value(v: Any, path: list[str | int], json_types: bool) -> tuple[list[str | int], str] | None:
    if json_types and not isinstance(v, Struct) and type(v) not in (*_JSON_SCALARS, float, str, dict, list, tuple):
        return path, f"{type(v).__name__} {v!r} is not a JSON value"
    if isinstance(v, float):
        return None if math.isfinite(v) else (path, f"non-finite number {v!r} is not allowed")
    if isinstance(v, str):
        if not v.isascii():
            try:
                v.encode("utf-8")
            except UnicodeEncodeError:
                return path, "string contains a lone surrogate (not UTF-8)"
        return None
    if isinstance(v, Struct):
        items: Any = ((f, getattr(v, f)) for f in v.__struct_fields__)
    elif isinstance(v, dict):
        items = ((str(k), x) for k, x in v.items())
    elif isinstance(v, list | tuple):
        items = enumerate(v)
    else:
        return None
    for k, x in items:
        bad = _find_bad_value(x, [*path, k], json_types)
        if bad is not None:
            return bad
    return None
