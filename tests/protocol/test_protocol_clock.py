"""Wrapping time and cycle arithmetic of the lifecycle rules."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from protocol.clock import diff_u32, is_newer_u16, time_sync

U32 = 1 << 32


def test_differences_across_the_wrap():
    assert diff_u32(5, U32 - 5) == 10
    assert diff_u32(U32 - 5, 5) == -10


def test_command_freshness_across_the_wrap():
    assert is_newer_u16(0, 65535) and is_newer_u16(3, 1)
    assert not is_newer_u16(1, 1) and not is_newer_u16(65535, 0)


@given(st.integers(0, U32 - 1), st.integers(-10**9, 10**9), st.integers(0, 20_000), st.integers(0, 5_000))
def test_time_sync_recovers_offset_and_rtt_for_symmetric_paths(t1, offset, one_way, turnaround):
    t2 = (t1 + one_way + offset) % U32  # board clock = host clock + offset
    t3 = (t2 + turnaround) % U32
    t4 = (t1 + 2 * one_way + turnaround) % U32
    rtt, estimated = time_sync(t1, t2, t3, t4)
    assert rtt == 2 * one_way
    assert estimated == offset
