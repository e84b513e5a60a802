"""The derived files match the spec; the vectors match the codecs; the budget holds."""

from __future__ import annotations

import dataclasses
import json

import cantools
import pytest

from protocol import budget, generate, spec, vectors
from protocol.framing import REJECT_REASONS


def test_committed_dbc_is_what_the_generator_writes_now():
    assert generate.DBC_PATH.read_text() == generate.render_dbc()
    assert len(cantools.database.load_file(generate.DBC_PATH).messages) > len(spec.MESSAGES)


def test_committed_doc_tables_are_what_the_generator_writes_now():
    doc = generate.DOC_PATH.read_text()
    assert doc == generate.render_doc(doc)
    assert generate.outdated() == []


def test_doc_generation_replaces_stale_tables():
    doc = generate.DOC_PATH.read_text()
    stale = doc.replace("| 0x21 | STATE |", "| 0x21 | STATE_OLD |")
    assert stale != doc and generate.render_doc(stale) == doc


def test_committed_vectors_are_what_the_codecs_produce_now():
    assert vectors.VECTORS_PATH.read_text() == vectors.render()
    assert vectors.check() == []


def test_vector_check_catches_a_changed_byte_and_a_wrong_reject(tmp_path):
    data = json.loads(vectors.VECTORS_PATH.read_text())
    serial = data["vectors"][0]["serial"]
    data["vectors"][0]["serial"] = serial[:-2] + f"{int(serial[-2:], 16) ^ 1:02x}"
    data["rejects"][0]["reason"] = "unknown_id"
    path = tmp_path / "vectors.json"
    path.write_text(json.dumps(data))
    errors = vectors.check(path)
    assert any("HELLO" in e and "serial" in e for e in errors)
    assert any(e.startswith("reject unknown_id") for e in errors)


def test_vectors_cover_every_message_and_rejection_reason():
    data = json.loads(vectors.VECTORS_PATH.read_text())
    assert {v["message"] for v in data["vectors"]} == set(spec.BY_NAME)
    assert {r["reason"] for r in data["rejects"]} == set(REJECT_REASONS)


def test_every_cycle_fits_the_uart_with_the_budget_margin_each_direction():
    for node in spec.NODES:
        assert budget.direction(node).worst_cycle_bytes <= budget.ALLOWED_BYTES_PER_CYCLE, node


def test_every_obstacle_is_refreshed_before_the_host_drops_it_as_stale():
    assert budget.obstacle_refresh_hz() > 1000 / spec.LIMIT["OBSTACLE_STALE_MS"]


def _changed(message: str, /, **changes) -> tuple[spec.Message, ...]:
    """A copy of the message table with one message changed."""
    return tuple(dataclasses.replace(m, **changes) if m.name == message else m for m in spec.MESSAGES)


def _field_changed(message: str, field: str, /, **changes) -> tuple[spec.Message, ...]:
    m = spec.BY_NAME[message]
    fields = tuple(dataclasses.replace(f, **changes) if f.name == field else f for f in m.fields)
    return _changed(message, fields=fields)


@pytest.mark.parametrize("table", [
    pytest.param(lambda: _field_changed("THRUSTER_CMD", "thrust_8", scale=0.02), id="field scale"),
    pytest.param(lambda: _field_changed("STATE", "x", wire="i32"), id="field wire type"),
    pytest.param(lambda: _field_changed("STATE", "x", name="x_m"), id="field name"),
    pytest.param(lambda: _changed("STATE", id=0x23), id="message id"),
    pytest.param(lambda: _changed("STATE", name="STATE2"), id="message name"),
    pytest.param(lambda: _changed("STATE", can_ids={spec.BOARD: 0x120}), id="CAN id"),
    pytest.param(lambda: _changed("STATE", fields=spec.BY_NAME["STATE"].fields[::-1]), id="field order"),
    pytest.param(lambda: _changed("ARM", fields=spec.BY_NAME["ARM"].fields * 2), id="extra field"),
    pytest.param(lambda: tuple(m for m in spec.MESSAGES if m.name != "OBSTACLE"), id="message removed"),
])
def test_schema_hash_changes_with_the_table(table):
    changed = table()
    assert changed != spec.MESSAGES
    assert spec.schema_hash(changed) != spec.SCHEMA_HASH
