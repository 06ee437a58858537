/* halfstep AVR firmware: the serial link, the commands, the dead man.
 *
 * The link is the framing Klipper documents (docs/firmware.md, "The wire"):
 * blocks of <len> <0x10|seq> <payload> <crc16> <0x7e>, VLQ integers, an ack
 * for every good block, identify serving the data dictionary (plain JSON:
 * the ids of this firmware's own commands, and its limits). The host reuses
 * halfstep's Klipper codec, transport and clock sync to speak it.
 *
 * Copyright (c) the halfstep developers. MIT licence (see LICENSE).
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/pgmspace.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/crc16.h>
#include <stdint.h>
#include <string.h>

#include "board.h"
#include "motors.h"

/* The protocol's version: the host refuses a board that speaks another
 * (3: queue_run has the add term; 4: its flags say a homing run, and the
 * switches: config_switch, get_switch, switch_state, motor_at_switch). */
#define VERSION "4"
#define STR_(x) #x
#define STR(x) STR_(x)

#define SYNC 0x7E
#define BLOCK_MIN 5
#define BLOCK_MAX 64
#define RECEIVE_WINDOW 192 /* bytes the host may have in flight (rx ring: 256) */

/* Message ids: 0 and 1 are fixed by the framing; the rest are ours. */
enum {
    MSG_IDENTIFY_RESPONSE = 0,
    MSG_IDENTIFY = 1,
    MSG_GET_CLOCK = 2,
    MSG_GET_UPTIME = 3,
    MSG_CONFIG_COILS = 4,
    MSG_CONFIG_DEADMAN = 5,
    MSG_QUEUE_RUN = 6,
    MSG_STOP_ALL = 7,
    MSG_REINIT = 8,
    MSG_GET_STATUS = 9,
    MSG_CLOCK = 10,
    MSG_UPTIME = 11,
    MSG_MOTOR_STATUS = 12,
    MSG_FAULT = 13,
    MSG_STOPPED = 14,
    MSG_REINIT_DONE = 15,
    MSG_STOP_AT = 16,
    MSG_MOTOR_STOPPED = 17,
    MSG_CONFIG_SWITCH = 18,
    MSG_GET_SWITCH = 19,
    MSG_SWITCH_STATE = 20,
    MSG_MOTOR_AT_SWITCH = 21,
};

static const char DICTIONARY[] PROGMEM =
    "{\"app\":\"halfstep-avr\",\"version\":\"halfstep-avr " VERSION "\","
    "\"commands\":{"
    "\"identify offset=%u count=%c\":1,"
    "\"get_clock\":2,"
    "\"get_uptime\":3,"
    "\"config_coils idle=%u\":4,"
    "\"config_deadman ticks=%u\":5,"
    "\"queue_run motor=%c clock=%u interval=%u count=%hu add=%hi flags=%c\":6,"
    "\"stop_all tag=%c\":7,"
    "\"reinit\":8,"
    "\"get_status motor=%c\":9,"
    "\"stop_at motor=%c steps=%u tag=%c\":16,"
    "\"config_switch motor=%c port=%c bit=%c flags=%c\":18,"
    "\"get_switch motor=%c\":19},"
    "\"responses\":{"
    "\"identify_response offset=%u data=%.*s\":0,"
    "\"clock clock=%u\":10,"
    "\"uptime high=%u clock=%u\":11,"
    "\"motor_status motor=%c steps=%u position=%i done=%c queued=%c clock=%u\":12,"
    "\"fault code=%c clock=%u\":13,"
    "\"stopped tag=%c clock=%u counts=%.*s\":14,"
    "\"motor_stopped motor=%c tag=%c steps=%u done=%c clock=%u\":17,"
    "\"switch_state motor=%c state=%c\":20,"
    "\"motor_at_switch motor=%c steps=%u done=%c clock=%u\":21,"
    "\"reinit_done clock=%u\":15},"
    "\"config\":{\"MCU\":\"" MCU_NAME "\",\"CLOCK_FREQ\":" STR(CLOCK_HZ) ","
    "\"SERIAL_BAUD\":" STR(BAUD) ",\"MOTORS\":" STR(MOTORS) ","
    "\"QUEUE_DEPTH\":" STR(QUEUE_DEPTH) ",\"MIN_INTERVAL\":" STR(MIN_INTERVAL) ","
    "\"TIMER_RESOLUTION\":1,\"MAX_COUNT\":65535,"
    /* board.h's MAX_INTERVAL, MIN_ADD and MAX_ADD (checked below) */
    "\"MAX_INTERVAL\":2147483647,\"MIN_ADD\":-32768,\"MAX_ADD\":32767,"
    "\"RECEIVE_WINDOW\":" STR(RECEIVE_WINDOW) "," BOARD_PINS
    "\"HALF_STEPS\":\"0x1,0x3,0x2,0x6,0x4,0xC,0x8,0x9\"}}";

#if MAX_INTERVAL != 2147483647UL || MIN_ADD != -32768 || MAX_ADD != 32767
#error "the dictionary's MAX_INTERVAL, MIN_ADD and MAX_ADD must be board.h's"
#endif

/* -- the serial port: interrupt-driven rings ------------------------------ */

static volatile uint8_t rx_ring[256];
static volatile uint8_t rx_head, rx_tail;
static volatile uint8_t tx_ring[256];
static volatile uint8_t tx_head, tx_tail;

ISR(UART_RX_vect)
{
    uint8_t byte = UART_UDR;
    if ((uint8_t)(rx_head + 1) != rx_tail)
        rx_ring[rx_head++] = byte; /* else dropped: the host's window prevents it */
}

ISR(UART_UDRE_vect)
{
    if (tx_head == tx_tail) {
        UART_UCSRB &= ~_BV(UDRIE0);
        return;
    }
    UART_UDR = tx_ring[tx_tail++];
}

static void uart_init(void)
{
#if BAUD > 1000000
    UART_UCSRA = _BV(U2X0); /* double speed: 2 Mbaud is UBRR 0 */
    UART_UBRR = (uint16_t)(F_CPU / 8 / BAUD - 1);
#else
    UART_UCSRA = 0; /* 250000 is UBRR 3, 1000000 UBRR 0, both exact */
    UART_UBRR = (uint16_t)(F_CPU / 16 / BAUD - 1);
#endif
    UART_UCSRC = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
    UART_UCSRB = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

static void tx_put(uint8_t byte)
{
    while ((uint8_t)(tx_head + 1) == tx_tail)
        ; /* full: the interrupt drains it */
    tx_ring[tx_head] = byte;
    tx_head++;
    UART_UCSRB |= _BV(UDRIE0);
}

/* -- blocks out ---------------------------------------------------------- */

static uint8_t next_seq; /* the sequence number the host's next block must have */
static uint8_t reported_done[MOTORS]; /* runs finished, as last told */
static uint8_t out_block[BLOCK_MAX];
static uint8_t out_len;

/* CRC-16/MCRF4XX, one byte: avr-libc's _crc_ccitt_update is this CRC
 * (polynomial 0x8408 reflected, initial 0xffff), in a few instructions. */
static inline uint16_t crc16_step(uint16_t crc, uint8_t data)
{
    return _crc_ccitt_update(crc, data);
}

static uint16_t crc16(const uint8_t *data, uint8_t len)
{
    uint16_t crc = 0xFFFF;
    while (len--)
        crc = crc16_step(crc, *data++);
    return crc;
}

static void out_begin(void) { out_len = 2; }

static void out_byte(uint8_t byte)
{
    if (out_len < BLOCK_MAX - 3)
        out_block[out_len++] = byte;
}

static void out_vlq(uint32_t value)
{
    int32_t v = (int32_t)value;
    if (v >= (3L << 26) || v < -(1L << 26))
        out_byte(((v >> 28) & 0x7F) | 0x80);
    if (v >= (3L << 19) || v < -(1L << 19))
        out_byte(((v >> 21) & 0x7F) | 0x80);
    if (v >= (3L << 12) || v < -(1L << 12))
        out_byte(((v >> 14) & 0x7F) | 0x80);
    if (v >= (3L << 5) || v < -(1L << 5))
        out_byte(((v >> 7) & 0x7F) | 0x80);
    out_byte(v & 0x7F);
}

static void out_end(void)
{
    out_block[0] = out_len + 3;
    out_block[1] = 0x10 | next_seq;
    uint16_t crc = crc16(out_block, out_len);
    out_block[out_len++] = crc >> 8;
    out_block[out_len++] = crc & 0xFF;
    out_block[out_len++] = SYNC;
    for (uint8_t i = 0; i < out_len; i++)
        tx_put(out_block[i]);
}

static void send_ack(void)
{
    out_begin();
    out_end();
}

static void send_clocked(uint8_t msgid)
{
    out_begin();
    out_vlq(msgid);
    out_vlq(clock_now());
    out_end();
}

static void send_status(uint8_t motor)
{
    struct motor_report report;
    motors_report(motor, &report);
    out_begin();
    out_vlq(MSG_MOTOR_STATUS);
    out_vlq(motor);
    out_vlq(report.steps);
    out_vlq((uint32_t)report.position);
    out_vlq(report.done);
    out_vlq(report.queued);
    out_vlq(clock_now());
    out_end();
}

/* A stop_at took effect: the motor's counters then, with the stop's tag
 * (the host matches the answer to its stop by it, never a motor_status sent
 * before the stop came). */
static void send_motor_stopped(uint8_t motor, uint8_t tag)
{
    struct motor_report report;
    motors_report(motor, &report);
    out_begin();
    out_vlq(MSG_MOTOR_STOPPED);
    out_vlq(motor);
    out_vlq(tag);
    out_vlq(report.steps);
    out_vlq(report.done);
    out_vlq(clock_now());
    out_end();
}

/* A homing run stopped at the motor's switch: the step counter then (the
 * motor's counters may have gone on since, with a run queued after it). */
static void send_at_switch(uint8_t motor, uint32_t steps)
{
    struct motor_report report;
    motors_report(motor, &report);
    out_begin();
    out_vlq(MSG_MOTOR_AT_SWITCH);
    out_vlq(motor);
    out_vlq(steps);
    out_vlq(report.done);
    out_vlq(clock_now());
    out_end();
}

static void send_switch_state(uint8_t motor)
{
    out_begin();
    out_vlq(MSG_SWITCH_STATE);
    out_vlq(motor);
    out_vlq(motors_switch_state(motor));
    out_end();
}

/* -- state ------------------------------------------------------------------ */

static uint8_t fault;
static uint32_t deadman_ticks; /* 0: off until the host sets it */
static uint32_t last_heard;

static void send_fault(void)
{
    out_begin();
    out_vlq(MSG_FAULT);
    out_vlq(fault);
    out_vlq(clock_now());
    out_end();
}

/* Every motor's counters in one block (a halt waits for it): per motor its
 * steps since reset (4 bytes, little-endian) and its runs finished (1 byte).
 * The tag is the stop_all's (0: a fault stopped them): the host takes the
 * counts of its own stop, not those of an earlier one. */
static void send_stopped(uint8_t tag)
{
    out_begin();
    out_vlq(MSG_STOPPED);
    out_vlq(tag);
    out_vlq(clock_now());
    out_vlq(MOTORS * 5);
    for (uint8_t m = 0; m < MOTORS; m++) {
        struct motor_report report;
        motors_report(m, &report);
        const uint8_t *steps = (const uint8_t *)&report.steps; /* AVR: little-endian */
        for (uint8_t i = 0; i < 4; i++)
            out_byte(steps[i]);
        out_byte(report.done);
        reported_done[m] = report.done;
    }
    out_end();
}

static void stop_everything(uint8_t tag)
{
    motors_stop_all();
    motors_news(); /* told in full just below */
    send_stopped(tag);
}

static void raise_fault(uint8_t code)
{
    fault = code;
    motors_stop_all();
    motors_news();
    send_fault();
    send_stopped(0);
}

/* -- commands in ------------------------------------------------------------ */

static const uint8_t *in_pos, *in_end;
static uint8_t in_error;

static uint32_t in_vlq(void)
{
    if (in_pos >= in_end) {
        in_error = 1;
        return 0;
    }
    uint8_t byte = *in_pos++;
    uint32_t value = byte & 0x7F;
    if ((byte & 0x60) == 0x60)
        value |= (uint32_t)-0x20;
    if (!(byte & 0x80))
        return value; /* one byte: the common case, fast */
    for (uint8_t i = 0; i < 4 && (byte & 0x80); i++) {
        if (in_pos >= in_end) {
            in_error = 1;
            return 0;
        }
        byte = *in_pos++;
        value = (value << 7) | (byte & 0x7F);
    }
    if (byte & 0x80)
        in_error = 1;
    return value;
}

static void identify(uint32_t offset, uint8_t count)
{
    uint16_t size = sizeof(DICTIONARY) - 1;
    if (offset > size)
        offset = size;
    if (count > size - offset)
        count = size - offset;
    if (count > 40)
        count = 40;
    out_begin();
    out_vlq(MSG_IDENTIFY_RESPONSE);
    out_vlq(offset);
    out_vlq(count);
    for (uint8_t i = 0; i < count; i++)
        out_byte(pgm_read_byte(&DICTIONARY[offset + i]));
    out_end();
}

static void dispatch(void)
{
    while (in_pos < in_end && !in_error) {
        uint8_t msgid = (uint8_t)in_vlq();
        switch (msgid) {
        case MSG_IDENTIFY: {
            uint32_t offset = in_vlq();
            uint8_t count = (uint8_t)in_vlq();
            if (!in_error)
                identify(offset, count);
            break;
        }
        case MSG_GET_CLOCK:
            send_clocked(MSG_CLOCK);
            break;
        case MSG_GET_UPTIME: {
            uint32_t now = clock_now();
            out_begin();
            out_vlq(MSG_UPTIME);
            out_vlq(clock_high(now));
            out_vlq(now);
            out_end();
            break;
        }
        case MSG_CONFIG_COILS: {
            uint32_t idle = in_vlq();
            if (!in_error)
                motors_set_idle(idle);
            break;
        }
        case MSG_CONFIG_DEADMAN: {
            uint32_t ticks = in_vlq();
            if (!in_error)
                deadman_ticks = ticks;
            break;
        }
        case MSG_QUEUE_RUN: {
            uint8_t motor = (uint8_t)in_vlq();
            uint32_t first = in_vlq();
            uint32_t interval = in_vlq();
            uint16_t count = (uint16_t)in_vlq();
            int16_t add = (int16_t)in_vlq();
            uint8_t flags = (uint8_t)in_vlq();
            if (in_error)
                break;
            if (fault) {
                send_fault(); /* refused until reinit */
                break;
            }
            uint8_t code = motors_queue(motor, first, interval, count, add, flags);
            if (code)
                raise_fault(code);
            break;
        }
        case MSG_STOP_ALL: {
            uint8_t tag = (uint8_t)in_vlq();
            if (!in_error)
                stop_everything(tag);
            break;
        }
        case MSG_REINIT:
            motors_reset();
            fault = FAULT_NONE;
            deadman_ticks = 0;
            memset(reported_done, 0, sizeof(reported_done));
            send_clocked(MSG_REINIT_DONE);
            break;
        case MSG_STOP_AT: {
            uint8_t motor = (uint8_t)in_vlq();
            uint32_t steps = in_vlq();
            uint8_t tag = (uint8_t)in_vlq();
            if (!in_error)
                motors_stop_at(motor, steps, tag);
            break;
        }
        case MSG_CONFIG_SWITCH: {
            uint8_t motor = (uint8_t)in_vlq();
            uint8_t port = (uint8_t)in_vlq();
            uint8_t bit = (uint8_t)in_vlq();
            uint8_t flags = (uint8_t)in_vlq();
            if (in_error)
                break;
            motors_set_switch(motor, port, bit, flags);
            send_switch_state(motor); /* SWITCH_NONE: refused */
            break;
        }
        case MSG_GET_SWITCH: {
            uint8_t motor = (uint8_t)in_vlq();
            if (!in_error)
                send_switch_state(motor);
            break;
        }
        case MSG_GET_STATUS: {
            uint8_t motor = (uint8_t)in_vlq();
            if (!in_error && motor < MOTORS)
                send_status(motor);
            break;
        }
        default:
            in_error = 1; /* an id we do not know: the rest cannot be read */
        }
    }
}

/* -- blocks in -------------------------------------------------------------- */

static uint8_t in_block[BLOCK_MAX];
static uint8_t in_len;
static uint16_t in_crc; /* of the block's bytes so far, up to its CRC */
static uint8_t skipping; /* after a bad block: bytes up to the next sync are dropped */

static void bad_block(void)
{
    in_len = 0;
    skipping = 1;
    send_ack(); /* a nak: it names the block still expected */
}

static void take_block(void)
{
    uint8_t len = in_block[0];
    uint16_t crc = in_crc; /* computed as the bytes came */
    if (in_block[len - 1] != SYNC || in_block[len - 3] != crc >> 8
        || in_block[len - 2] != (crc & 0xFF)) {
        bad_block();
        return;
    }
    in_len = 0;
    last_heard = clock_now();
    if ((in_block[1] & 0x0F) != next_seq) {
        send_ack(); /* a nak, or a block already taken: the host resends */
        return;
    }
    next_seq = (next_seq + 1) & 0x0F;
    send_ack();
    in_pos = in_block + 2;
    in_end = in_block + len - 3;
    in_error = 0;
    dispatch();
}

static void take_byte(uint8_t byte)
{
    if (skipping) {
        if (byte == SYNC)
            skipping = 0;
        return;
    }
    if (in_len == 0) {
        if (byte == SYNC)
            return; /* a sync byte between blocks */
        if (byte < BLOCK_MIN || byte > BLOCK_MAX) {
            bad_block();
            return;
        }
    } else if (in_len == 1 && (byte & 0xF0) != 0x10) {
        in_len = 0;
        skipping = byte != SYNC;
        send_ack();
        return;
    }
    if (in_len == 0)
        in_crc = 0xFFFF;
    if (in_len < in_block[0] - 3 || in_len == 0)
        in_crc = crc16_step(in_crc, byte);
    in_block[in_len++] = byte;
    if (in_len == in_block[0])
        take_block();
}

/* -- the main loop ---------------------------------------------------------- */

static void report_finished_runs(void)
{
    for (uint8_t m = 0; m < MOTORS; m++) {
        uint8_t tag;
        uint32_t steps;
        struct motor_report report;
        motors_report(m, &report);
        if (motors_at_switch(m, &steps)) {
            /* before a stop's answer: the stop may have come after it */
            reported_done[m] = report.done;
            send_at_switch(m, steps);
        }
        if (motors_stopped(m, &tag)) {
            reported_done[m] = report.done;
            send_motor_stopped(m, tag);
        } else if (report.done != reported_done[m]) {
            reported_done[m] = report.done;
            send_status(m);
        }
    }
}

int main(void)
{
    MCUSR = 0;
    wdt_disable();
    motors_init();
    clock_init();
    uart_init();
    sei();
    for (;;) {
        while (rx_tail != rx_head) {
            uint8_t byte = rx_ring[rx_tail];
            rx_tail++;
            take_byte(byte);
        }
        /* Only when there is news: each byte at 1 Mbaud leaves 160 cycles. */
        if (motors_news())
            report_finished_runs();
        if (clock_wrapped() && deadman_ticks && !fault && motors_busy()
            && (int32_t)(clock_now() - last_heard) > (int32_t)deadman_ticks)
            raise_fault(FAULT_DEADMAN);
        cli();
        if (rx_tail == rx_head) {
            sleep_enable(); /* idle sleep: woken by a byte, a step, the overflow */
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
