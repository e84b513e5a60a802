"""Hypothesis strategies for protocol messages and streams, shared by the protocol tests."""

from __future__ import annotations

from hypothesis import strategies as st

from protocol import spec
from protocol.codec import CODECS, MessageCodec, valid_raws


def raw_field(field: spec.Field) -> st.SearchStrategy[int]:
    raws = valid_raws(field)
    if isinstance(raws, range):  # integers() favours the ends of the range
        return st.integers(raws.start, raws.stop - 1)
    return st.sampled_from(raws)


def message_of(codec: MessageCodec) -> st.SearchStrategy:
    """Messages whose values are exactly representable (built from raw values)."""
    return st.tuples(*[raw_field(f) for f in codec.spec.fields]).map(codec.from_raw)


messages = st.sampled_from(list(CODECS.values())).flatmap(message_of)
