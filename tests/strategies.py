"""Hypothesis strategies of valid values of any msgspec type, read from the type itself.

`valid(tp)` draws values that satisfy every declared constraint (bounds, literals, array
lengths, required members; optional members set or left at their default), so a property
such as decode(encode(m)) == m is tested on the whole declared space of a message, not on
a few hand-written samples. Cross-field rules the types cannot state (a SimCommand's
action needs its argument) are left to the caller (`zenflock.messages.check`).
"""

from __future__ import annotations

from functools import cache
from typing import Any

import msgspec
from hypothesis import strategies as st

FLOAT_LIMIT = 1e300  # beyond float32-ish concerns; any finite double round-trips in JSON
INT_LIMIT = 2**53


def _bounds(t: Any, limit: float) -> tuple[Any, Any]:
    lo = t.ge if t.ge is not None else t.gt
    hi = t.le if t.le is not None else t.lt
    return (-limit if lo is None else lo), (limit if hi is None else hi)


def _strategy(t: msgspec.inspect.Type) -> st.SearchStrategy[Any]:
    ins = msgspec.inspect
    if isinstance(t, ins.Metadata):
        return _strategy(t.type)
    if isinstance(t, ins.NoneType):
        return st.none()
    if isinstance(t, ins.BoolType):
        return st.booleans()
    if isinstance(t, ins.IntType):
        lo, hi = _bounds(t, INT_LIMIT)
        return st.integers(min_value=int(lo), max_value=int(hi))
    if isinstance(t, ins.FloatType):
        lo, hi = _bounds(t, FLOAT_LIMIT)
        return st.floats(min_value=lo, max_value=hi, allow_nan=False, allow_infinity=False)
    if isinstance(t, ins.StrType):
        return st.text(max_size=12)
    if isinstance(t, ins.LiteralType):
        return st.sampled_from(t.values)
    if isinstance(t, ins.UnionType):
        return st.one_of([_strategy(u) for u in t.types])
    if isinstance(t, ins.TupleType):
        return st.tuples(*[_strategy(u) for u in t.item_types])
    if isinstance(t, ins.VarTupleType):
        return st.lists(_strategy(t.item_type), max_size=3).map(tuple)
    if isinstance(t, ins.ListType):
        return st.lists(_strategy(t.item_type), max_size=3)
    if isinstance(t, ins.DictType):
        return st.dictionaries(_strategy(t.key_type), _strategy(t.value_type), max_size=3)
    if isinstance(t, ins.StructType):
        required = {f.name: _strategy(f.type) for f in t.fields if f.required}
        optional = {f.name: _strategy(f.type) for f in t.fields if not f.required}
        return st.fixed_dictionaries(required, optional=optional).map(lambda kw: t.cls(**kw))
    raise TypeError(f"no strategy for {t!r}")


@cache
def valid(tp: Any) -> st.SearchStrategy[Any]:
    """Valid values of the msgspec type `tp` (a Struct class, a container, a scalar)."""
    return _strategy(msgspec.inspect.type_info(tp))
