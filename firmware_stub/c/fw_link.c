/* The link layer: see fw_link.h. Each function names the Python it transcribes. */
#include "fw_link.h"

#include <math.h>
#include <string.h>

uint16_t fw_crc16(const uint8_t *data, size_t n)
{
    /* Bitwise (docs/PROTOCOL.md 2): 8 shifts a byte, about 100 bytes a cycle, no 512 B table. */
    uint16_t crc = 0xFFFFu;
    for (size_t i = 0; i < n; i++) {
        crc ^= (uint16_t)(data[i] << 8);
        for (int b = 0; b < 8; b++)
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}

bool fw_to_raw(double value, double scale, int64_t lo, int64_t hi, int64_t *raw)
{
    /* protocol/codec.py to_raw: floor(|v / s| + 0.5) with the sign of v / s. */
    double scaled = value / scale;
    if (!isfinite(scaled))
        return false;
    double magnitude = floor(fabs(scaled) + 0.5);
    double rounded = scaled < 0 ? -magnitude : magnitude;
    if (rounded < (double)lo || rounded > (double)hi)
        return false;
    *raw = (int64_t)rounded;
    return true;
}

bool fw_real_to_raw(fw_real value, double scale, double inv_scale, int64_t lo, int64_t hi, int64_t *raw)
{
#ifdef FW_REAL_FLOAT
    (void)scale;
    double scaled = (double)value * inv_scale;
    if (!isfinite(scaled) || fabs(scaled) > 9.0e15)
        return false;
    int64_t magnitude = (int64_t)(fabs(scaled) + 0.5); /* truncation of a positive: the floor */
    int64_t rounded = scaled < 0 ? -magnitude : magnitude;
    if (rounded < lo || rounded > hi)
        return false;
    *raw = rounded;
    return true;
#else
    (void)inv_scale;
    return fw_to_raw(value, scale, lo, hi, raw);
#endif
}

bool fw_field_to_raw(const ap_field_t *field, double value, int64_t *raw)
{
    static const int64_t lo[] = {0, 0, 0, -32768, -2147483647 - 1}, hi[] = {255, 65535, 4294967295, 32767, 2147483647};
    if (field->type > 4)
        return false;
    if (field->scale == 0.0) { /* an integer field: the value must be an integer */
        if (!(value == floor(value)) || value < (double)lo[field->type] || value > (double)hi[field->type])
            return false;
        *raw = (int64_t)value;
    } else if (!fw_to_raw(value, field->scale, lo[field->type], hi[field->type], raw)) {
        return false;
    }
    if (field->enum_kind == 1)
        return *raw >= 0 && *raw < 32 && ((field->enum_mask >> *raw) & 1u);
    if (field->enum_kind == 2)
        return ((uint64_t)*raw & ~(uint64_t)field->enum_mask) == 0;
    return true;
}

/* ------------------------------------------------------------------ sequence numbers */

static uint32_t shl32(uint32_t x, unsigned n) { return n >= 32u ? 0u : x << n; }

seq_event_t seq_observe(seq_tracker_t *t, unsigned stream, uint8_t seq)
{
    /* protocol/sequence.py SeqTracker.observe */
    seq_stream_t *s = &t->streams[stream];
    if (!s->active) {
        s->active = 1;
        s->newest = seq;
        s->seen = 1u;
        s->missing = 0u;
        return SEQ_FIRST;
    }
    unsigned ahead = (uint8_t)(seq - s->newest);
    if (ahead == 1u) {
        s->newest = seq;
        s->seen = (s->seen << 1) | 1u;
        s->missing = s->missing << 1;
        return SEQ_IN_ORDER;
    }
    if (ahead == 0u) {
        t->duplicate++;
        return SEQ_DUPLICATE;
    }
    if (ahead < 128u) {
        t->lost += ahead - 1u;
        s->newest = seq;
        s->seen = shl32(s->seen, ahead) | 1u;
        /* bits 1 .. ahead-1 of the window are the skipped numbers */
        uint32_t skipped = ahead >= 32u ? 0xFFFFFFFFu : (uint32_t)((1u << ahead) - 1u);
        s->missing = shl32(s->missing, ahead) | (skipped & ~1u);
        return SEQ_GAP;
    }
    unsigned behind = 256u - ahead;
    if (behind >= 32u) {
        t->resync++;
        s->newest = seq;
        s->seen = 1u;
        s->missing = 0u;
        return SEQ_RESYNC;
    }
    uint32_t bit = 1u << behind;
    if (s->seen & bit) {
        t->duplicate++;
        return SEQ_DUPLICATE;
    }
    if (s->missing & bit) {
        t->lost--;
        s->missing &= ~bit;
    }
    s->seen |= bit;
    t->reordered++;
    return SEQ_REORDERED;
}

void seq_forget_streams(seq_tracker_t *t)
{
    for (unsigned k = 0; k < SEQ_MAX_STREAMS; k++)
        t->streams[k].active = 0;
}

/* ------------------------------------------------------------------ serial framing */

const serial_table_t fw_host_table = {AP_WIRE_VERSION, AP_ID_HELLO, ap_payload_size, ap_message_index};
const serial_table_t fw_plant_table = {PL_PLANT_LINK_VERSION, -1, pl_payload_size, pl_message_index};

void serial_decoder_init(serial_decoder_t *d, const serial_table_t *table, uint8_t *storage, size_t cap,
                         seq_tracker_t *seq)
{
    memset(d, 0, sizeof *d);
    d->seq = seq;
    d->table = table;
    d->buf = storage;
    d->cap = cap;
    d->crc_fail_end = -1;
}

static size_t find_sof(const uint8_t *buf, size_t from, size_t n)
{
    for (size_t j = from; j + 1 < n; j++)
        if (buf[j] == AP_SOF0 && buf[j + 1] == AP_SOF1)
            return j;
    return (size_t)-1;
}

/* protocol/framing.py StreamDecoder._scan */
static void scan(serial_decoder_t *d, bool final, fw_on_message_fn cb, void *ctx)
{
    uint8_t *buf = d->buf;
    size_t n = d->n, i = 0;
    serial_counters_t *c = &d->c;
    for (;;) {
        size_t j = find_sof(buf, i, n);
        if (j == (size_t)-1) {
            /* A trailing first marker byte may be completed by the next piece. */
            size_t keep = (!final && n > i && buf[n - 1] == AP_SOF0) ? n - 1 : n;
            c->bytes_discarded += (uint32_t)(keep - i);
            i = keep;
            break;
        }
        c->bytes_discarded += (uint32_t)(j - i);
        if (n - j < AP_HEADER_SIZE) {
            if (!final) {
                i = j;
                break;
            }
            c->truncated++;
            c->bytes_discarded++;
            i = j + 1;
            continue;
        }
        uint8_t version = buf[j + 2], id = buf[j + 3], seq = buf[j + 4], length = buf[j + 5];
        uint8_t size = d->table->payload_size(id);
        if (version != d->table->version && (int)id != d->table->exempt_id) {
            c->wrong_version++;
        } else if (size == 0) {
            c->unknown_id++;
        } else if (length != size) {
            c->bad_length++;
        } else {
            size_t end = j + AP_HEADER_SIZE + length + AP_CRC_SIZE;
            if (end > n) {
                if (!final) {
                    i = j;
                    break;
                }
                c->truncated++;
            } else if (fw_crc16(buf + j + 2, end - 2 - (j + 2)) != (uint16_t)(buf[end - 2] | (buf[end - 1] << 8))) {
                c->bad_crc++;
                if (d->crc_fail_end <= (int32_t)j)
                    d->crc_fail_end = (int32_t)end;
            } else {
                if ((int32_t)j < d->crc_fail_end) {
                    /* The failed span reached into this frame: it was cut short. */
                    c->bad_crc--;
                    c->truncated++;
                }
                d->crc_fail_end = -1;
                c->frames_ok++;
                fw_received_t r;
                r.id = id;
                r.seq = seq;
                r.version = version;
                r.event = d->seq ? seq_observe(d->seq, (unsigned)d->table->stream_of(id), seq) : SEQ_FIRST;
                r.payload = buf + j + AP_HEADER_SIZE;
                cb(ctx, &r);
                i = end;
                continue;
            }
        }
        c->bytes_discarded++;
        i = j + 1;
    }
    memmove(buf, buf + i, n - i);
    d->n = n - i;
    d->crc_fail_end = d->crc_fail_end - (int32_t)i < 0 ? -1 : d->crc_fail_end - (int32_t)i;
}

void serial_decoder_feed(serial_decoder_t *d, const uint8_t *data, size_t n, fw_on_message_fn cb, void *ctx)
{
    /* What stays after a scan is less than one frame, so feeding in pieces of the free space
     * gives the result of feeding everything at once. */
    d->c.bytes_in += (uint32_t)n;
    while (n > 0) {
        size_t take = d->cap - d->n < n ? d->cap - d->n : n;
        memcpy(d->buf + d->n, data, take);
        d->n += take;
        data += take;
        n -= take;
        scan(d, false, cb, ctx);
    }
}

void serial_decoder_flush(serial_decoder_t *d, fw_on_message_fn cb, void *ctx) { scan(d, true, cb, ctx); }

size_t serial_encode_frame(uint8_t version, uint8_t id, uint8_t seq, const uint8_t *payload, uint8_t len,
                           uint8_t *out)
{
    out[0] = AP_SOF0;
    out[1] = AP_SOF1;
    out[2] = version;
    out[3] = id;
    out[4] = seq;
    out[5] = len;
    memcpy(out + AP_HEADER_SIZE, payload, len);
    uint16_t crc = fw_crc16(out + 2, (size_t)len + 4u);
    out[AP_HEADER_SIZE + len] = (uint8_t)crc;
    out[AP_HEADER_SIZE + len + 1] = (uint8_t)(crc >> 8);
    return (size_t)AP_HEADER_SIZE + len + AP_CRC_SIZE;
}

/* ------------------------------------------------------------------ the port */

#ifdef FW_EMULATOR
/* The idle-line time of the QEMU image (docs/FIRMWARE.md, "Bytes under QEMU"): QEMU's USART
 * is not paced by a baud clock; it hands the image one byte at a time as its threads are
 * scheduled, and on this 2-core machine it held bytes inside a frame 2 ms or more apart 40-60
 * times in 4 s of the pool in realtime, up to 15 ms (the image instrumented, load about 1).
 * With 2 ms, 3-10 % of host frames were dropped; with 20 ms none of 448. A real UART never
 * pauses inside a frame its sender wrote at once: the board image keeps 2 ms. */
#define FW_IDLE_FLUSH_US (AP_IDLE_FLUSH_US * 10u)
#else
#define FW_IDLE_FLUSH_US AP_IDLE_FLUSH_US
#endif

void fw_port_init(fw_port_t *port, fw_link_kind_t kind, uint8_t node)
{
    memset(port, 0, sizeof *port);
    port->kind = kind;
    port->node = node;
    if (kind == FW_LINK_SERIAL)
        serial_decoder_init(&port->u.serial.dec, &fw_host_table, port->u.serial.storage,
                            sizeof port->u.serial.storage, &port->u.serial.seq);
}

void fw_port_poll(fw_port_t *port, uint32_t now_us, fw_on_message_fn cb, void *ctx)
{
    if (port->kind == FW_LINK_SERIAL) {
        /* SerialPort.poll: the idle-line rule (LINK-SER-3) */
        if (port->u.serial.dec.n && port->u.serial.has_last_rx &&
            diff_u32(now_us, port->u.serial.last_rx_us) >= (int32_t)FW_IDLE_FLUSH_US)
            serial_decoder_flush(&port->u.serial.dec, cb, ctx);
        return;
    }
    /* CanReassembler.expire (LINK-CAN-2) */
    for (unsigned k = 0; k < AP_N_CAN_BASES; k++) {
        can_partial_t *p = &port->u.can.partials[k];
        if (p->active && diff_u32(now_us, p->started_us) > (int32_t)(AP_CAN_REASSEMBLY_TIMEOUT_MS * 1000u)) {
            port->u.can.c.timeout++;
            p->active = 0;
        }
    }
}

void fw_port_feed_bytes(fw_port_t *port, const uint8_t *data, size_t n, uint32_t now_us, fw_on_message_fn cb,
                        void *ctx)
{
    fw_port_poll(port, now_us, cb, ctx); /* an idle gap before these bytes ends the unfinished frame first */
    if (n) {
        serial_decoder_feed(&port->u.serial.dec, data, n, cb, ctx);
        port->u.serial.has_last_rx = true;
        port->u.serial.last_rx_us = now_us;
    }
}

void fw_port_mark_busy(fw_port_t *port, uint32_t now_us)
{
    port->u.serial.has_last_rx = true;
    port->u.serial.last_rx_us = now_us;
}

void fw_port_feed_frame(fw_port_t *port, const fw_can_frame_t *frame, uint32_t now_us, fw_on_message_fn cb,
                        void *ctx)
{
    /* CanPort.feed, then CanReassembler.feed */
    const ap_can_route_t *route = frame->id <= 0x7FFu ? ap_can_route((int32_t)frame->id) : NULL;
    if (route != NULL && ap_can_bases[route->base].sender == port->node) {
        port->u.can.own_frames++;
        fw_port_poll(port, now_us, cb, ctx);
        return;
    }
    can_counters_t *c = &port->u.can.c;
    c->frames_in++;
    fw_port_poll(port, now_us, cb, ctx);
    if (route == NULL) {
        c->unknown_id++;
        return;
    }
    if (frame->dlc != route->dlc) {
        c->bad_length++; /* the unfinished message, if any, is kept */
        return;
    }
    const ap_can_base_t *base = &ap_can_bases[route->base];
    can_partial_t *p = &port->u.can.partials[route->base];
    uint8_t seq = frame->data[0];
    if (p->active && p->seq != seq) {
        c->incomplete++;
        p->active = 0;
    }
    if (!p->active) {
        p->active = 1;
        p->seq = seq;
        p->have = 0;
        p->started_us = now_us;
    }
    uint8_t bit = (uint8_t)(1u << route->fragment);
    if (p->have & bit) {
        c->duplicate_fragment++; /* the first copy is kept */
        return;
    }
    size_t offset = 0;
    for (unsigned k = 0; k < route->fragment; k++)
        offset += base->fragment_sizes[k];
    memcpy(p->payload + offset, frame->data + 1, (size_t)route->dlc - 1u);
    p->have |= bit;
    if (p->have != (uint8_t)((1u << base->n_fragments) - 1u))
        return;
    p->active = 0;
    c->messages_ok++;
    fw_received_t r;
    r.id = base->msg_id;
    r.seq = seq;
    r.version = AP_WIRE_VERSION;
    r.event = seq_observe(&port->u.can.seq, route->base, seq);
    r.payload = p->payload;
    cb(ctx, &r);
}

void fw_port_reset_rx_sequence(fw_port_t *port)
{
    seq_forget_streams(port->kind == FW_LINK_SERIAL ? &port->u.serial.seq : &port->u.can.seq);
}

void fw_port_flush(fw_port_t *port, fw_on_message_fn cb, void *ctx)
{
    if (port->kind == FW_LINK_SERIAL) {
        serial_decoder_flush(&port->u.serial.dec, cb, ctx);
        return;
    }
    for (unsigned k = 0; k < AP_N_CAN_BASES; k++)
        if (port->u.can.partials[k].active) {
            port->u.can.c.incomplete++;
            port->u.can.partials[k].active = 0;
        }
}

void fw_port_serial_counters(const fw_port_t *port, serial_counters_t *out) { *out = port->u.serial.dec.c; }

void fw_port_can_counters(const fw_port_t *port, can_counters_t *out) { *out = port->u.can.c; }

void fw_port_counters(const fw_port_t *port, fw_link_counters_t *out)
{
    memset(out, 0, sizeof *out);
    out->messages_tx = port->messages_tx;
    const seq_tracker_t *s;
    if (port->kind == FW_LINK_SERIAL) {
        const serial_counters_t *c = &port->u.serial.dec.c;
        out->messages_rx = c->frames_ok;
        out->bad_crc = c->bad_crc;
        out->bad_length = c->bad_length;
        out->unknown_id = c->unknown_id;
        out->wrong_version = c->wrong_version;
        out->truncated = c->truncated;
        s = &port->u.serial.seq;
    } else {
        const can_counters_t *c = &port->u.can.c;
        out->messages_rx = c->messages_ok;
        out->bad_length = c->bad_length;
        out->unknown_id = c->unknown_id;
        out->incomplete = c->incomplete;
        out->timeout = c->timeout;
        s = &port->u.can.seq;
    }
    out->seq_lost = s->lost;
    out->seq_duplicate = s->duplicate;
    out->seq_reordered = s->reordered;
    out->seq_resync = s->resync;
}

size_t fw_port_tx_size(const fw_port_t *port, uint8_t id)
{
    if (port->kind == FW_LINK_SERIAL)
        return (size_t)ap_payload_size(id) + AP_HEADER_SIZE + AP_CRC_SIZE;
    int base = ap_can_base_index(id, port->node);
    return base < 0 ? 0u : ap_can_bases[base].n_fragments;
}

uint8_t fw_port_next_seq(fw_port_t *port, uint8_t id)
{
    int k = ap_message_index(id);
    uint8_t seq = port->tx_seq[k];
    port->tx_seq[k] = (uint8_t)(seq + 1u);
    port->messages_tx++;
    return seq;
}

size_t fw_port_encode_serial(fw_port_t *port, uint8_t id, const uint8_t *payload, uint8_t *out)
{
    uint8_t seq = fw_port_next_seq(port, id);
    return serial_encode_frame(AP_WIRE_VERSION, id, seq, payload, ap_payload_size(id), out);
}

size_t fw_port_encode_can(fw_port_t *port, uint8_t id, const uint8_t *payload, fw_can_frame_t *out)
{
    return fw_can_encode(id, port->node, fw_port_next_seq(port, id), payload, out);
}

size_t fw_can_encode(uint8_t id, uint8_t sender, uint8_t seq, const uint8_t *payload, fw_can_frame_t *out)
{
    int index = ap_can_base_index(id, sender);
    if (index < 0)
        return 0;
    const ap_can_base_t *base = &ap_can_bases[index];
    size_t offset = 0;
    for (unsigned k = 0; k < base->n_fragments; k++) {
        out[k].id = (uint32_t)base->can_id + k;
        out[k].dlc = (uint8_t)(base->fragment_sizes[k] + 1u);
        out[k].data[0] = seq;
        memcpy(out[k].data + 1, payload + offset, base->fragment_sizes[k]);
        offset += base->fragment_sizes[k];
    }
    return base->n_fragments;
}
