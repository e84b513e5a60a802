"""Hypothesis strategies for protocol messages and streams, shared by the protocol tests."""

from __future__ import annotations

import enum

from hypothesis import strategies as st

from protocol import spec
from protocol.codec import CODECS, MessageCodec


def raw_field(field: spec.Field) -> st.SearchStrategy[int]:
    if field.enum is not None and issubclass(field.enum, enum.IntFlag):
        return st.integers(0, sum(field.enum))
    if field.enum is not None:
        return st.sampled_from([member.value for member in field.enum])
    lo, hi = field.raw_range
    return st.integers(lo, hi)


def message_of(codec: MessageCodec) -> st.SearchStrategy:
    """Messages whose values are exactly representable (built from raw values)."""
    return st.tuples(*[raw_field(f) for f in codec.spec.fields]).map(codec.from_raw)


messages = st.sampled_from(list(CODECS.values())).flatmap(message_of)
