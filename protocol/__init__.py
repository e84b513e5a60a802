"""Host <-> interface-board wire protocol (docs/PROTOCOL.md). Stands alone: a C firmware
implements the same thing, tested against protocol/vectors.json.

spec          the message table, enums, timeouts: the single source of truth
codec         typed messages <-> payload bytes
crc           CRC-16/IBM-3740 (CCITT-FALSE)
framing       serial frames; StreamDecoder, the incremental receiver
sequence      per-stream sequence numbers: the senders' counters, loss / duplicate / reorder tracking
can_mapping   CAN 2.0 fragments, CanReassembler, python-can helpers
clock         wrapping time and cycle arithmetic for the lifecycle rules
budget        serial and CAN bandwidth budget
generate      writes auvhil.dbc and the tables of docs/PROTOCOL.md
vectors       writes and checks vectors.json

Used so far only by the tests, and kept as the API the transports of the end-to-end issue will
use: framing.SerialEncoder, can_mapping.CanEncoder, codec.encode_payload / decode_payload,
spec.BY_ID and the clock module.
"""
