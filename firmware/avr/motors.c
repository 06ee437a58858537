/* halfstep AVR firmware: the clock, the run queues and the step interrupt.
 *
 * The clock is Timer1 counting every CPU cycle (16 MHz), extended to 32 bits
 * by its overflow interrupt (and to 48 by a second word, for get_uptime).
 * Each motor has a queue of runs: first step's tick, interval, count, add
 * and direction: step 1 at the first tick, each next one `interval` ticks
 * after the one before, and the interval grows by `add` after each step
 * (Klipper's queue_step term): a ramp is a few runs, not one per step. Output compare A fires at the earliest event of all motors (a
 * step, or the release of a motor's coils after its idle time); when that
 * is more than 65,536 ticks away it fires once per timer period until the
 * upper bits match too.
 *
 * Homing (RUN_HOME): before each step of a homing run its motor's switch is
 * read; pressed, the step is not made and the homing run ends there (its
 * chunks are dropped, up to the one marked RUN_HOME_END; a run queued after
 * it goes on). After the last step of the RUN_HOME_END chunk the switch is
 * read once more, one interval later (the `tail`), where the next step would
 * have been: a switch the last step pressed counts. A read that says
 * pressed is read again SWITCH_CONFIRMS times, CONFIRM_TICKS apart, the
 * step waiting: only if every read says pressed does the switch end the
 * run, so a spike on its wire (a coil switching beside it) shorter than
 * that does not; after a spike the step is made at once and the rest of the
 * run follows it at its intervals (never two steps closer than the run's
 * interval; a run queued after it starts on its own tick). The step counter then
 * is reported (motors_at_switch), so the host's count is exact. A chunk of
 * that homing run sent before the host heard of it (RUN_HOME without
 * RUN_HOME_START) is dropped as it comes, counted as finished: the switch
 * ended its run.
 *
 * Copyright (c) the halfstep developers. MIT licence (see LICENSE).
 */
#include "motors.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <stddef.h>

/* IN1..IN4 for each of the eight half-steps: one coil, two, one, ... */
static const uint8_t PHASES[8] = {0x1, 0x3, 0x2, 0x6, 0x4, 0xC, 0x8, 0x9};

struct run {
    uint32_t first;
    uint32_t interval; /* from step 1 to step 2 */
    uint16_t count;
    int16_t add;       /* the interval changes by this after each step */
    uint8_t flags;     /* RUN_DIR, RUN_HOME, RUN_HOME_END */
};

/* The scalars first and the queue last: every field run_events() reads is
 * then within 63 bytes of the struct's address, the reach of the AVR's
 * displacement loads (ldd Y+q), so one pointer walks the motors. With the
 * queue (416 bytes on the Mega) first, avr-gcc 5.4 kept a pointer per field
 * once the homing fields came, spilled most of them to the stack and
 * stepped each one for every motor of every interrupt: 73 instructions
 * between motors instead of 13, some 500 cycles an interrupt at six motors
 * (a byte at 1 Mbaud is 160), and six ramps at once came late. */
struct motor {
    uint8_t head, len;  /* len counts the stepping run too (queue[head]) */
    uint8_t stepping;   /* queue[head] is under way */
    uint8_t held;       /* coils on */
    uint8_t phase;
    uint8_t done;
    uint8_t stop_armed; /* stop once steps == stop_at */
    uint8_t stop_runs;  /* the runs the armed stop ends (queued before it came) */
    uint8_t stopped;    /* a stop_at took effect: to be reported */
    uint8_t stop_tag;   /* the host's tag of the last stop_at */
    uint16_t left;      /* steps left of the stepping run */
    int16_t add;        /* the stepping run's add */
    uint32_t interval;  /* from its next step to the one after */
    uint32_t next;      /* the tick of its next event (step or release) */
    uint32_t last;      /* its last step */
    uint32_t steps;
    uint32_t stop_at;
    int32_t position;
    /* the homing switch (after the step's hot path) */
    uint32_t switch_steps; /* the step counter when the switch stopped it */
    volatile uint8_t *switch_pin;
    uint8_t switch_mask;   /* the switch's bit in its PIN register (0: none) */
    uint8_t switch_active; /* the bit's value when pressed */
    uint8_t tail;          /* a homing run's steps are made: its last switch read is due */
    uint8_t at_switch;     /* a homing run stopped at the switch: to be reported */
    uint8_t home_over;     /* and its chunks still to come are dropped */
    uint8_t confirms;      /* reads since the switch first read pressed (0: none) */
    struct run queue[QUEUE_DEPTH];
};
/* Every field before the queue is within reach of one pointer's ldd Y+q. */
_Static_assert(offsetof(struct motor, queue) <= 64, "struct motor: keep the queue last");

static volatile uint16_t clock_hi;  /* bits 16..31 */
static volatile uint16_t clock_top; /* bits 32..47 */
static struct motor motors[MOTORS];
static volatile uint8_t *const ports[MOTORS] = BOARD_PORTS;
static volatile uint8_t *const ddrs[MOTORS] = BOARD_DDRS;
static const uint8_t shifts[MOTORS] = BOARD_SHIFTS;
static volatile uint8_t *const switch_regs[] = SWITCH_PIN_REGS;
static const char switch_ports[] = SWITCH_PORTS;
static uint32_t idle_ticks = CLOCK_HZ; /* 1 s: a held 28BYJ-48 heats up */
/* A homing switch that reads pressed is read this many times more, this far
 * apart, before it counts (0.2 ms in all; Klipper's endstops sample 4 times
 * over 45 us). Apart from them is more than one pass of the step interrupt
 * (about 900 cycles), so each read is its own interrupt, at its tick. */
#define SWITCH_CONFIRMS 2
#define CONFIRM_TICKS (CLOCK_HZ / 10000) /* 0.1 ms */
static uint32_t timer_next;
static volatile uint8_t news, wrapped;
static uint8_t timer_armed;

ISR(TIMER1_OVF_vect)
{
    if (++clock_hi == 0)
        clock_top++;
    wrapped = 1;
}

uint8_t motors_news(void)
{
    uint8_t sreg = SREG;
    cli();
    uint8_t value = news;
    news = 0;
    SREG = sreg;
    return value;
}

uint8_t clock_wrapped(void)
{
    uint8_t sreg = SREG;
    cli();
    uint8_t value = wrapped;
    wrapped = 0;
    SREG = sreg;
    return value;
}

/* With interrupts off. */
static uint32_t now_locked(void)
{
    uint16_t lo = TCNT1;
    uint16_t hi = clock_hi;
    if ((TIFR1 & _BV(TOV1)) && lo < 0x8000)
        hi++; /* it wrapped, and its interrupt is still pending */
    return ((uint32_t)hi << 16) | lo;
}

uint32_t clock_now(void)
{
    uint8_t sreg = SREG;
    cli();
    uint32_t now = now_locked();
    SREG = sreg;
    return now;
}

uint32_t clock_high(uint32_t low)
{
    uint8_t sreg = SREG;
    cli();
    uint32_t now = now_locked();
    uint16_t top = clock_top;
    if ((TIFR1 & _BV(TOV1)) && (uint16_t)(now >> 16) == 0 && clock_hi == 0xFFFF)
        top++;
    SREG = sreg;
    /* low was read a moment ago: if it is ahead of now, the top word wrapped since */
    if (low > now)
        top--;
    return top;
}

void clock_init(void)
{
    TCCR1A = 0;
    TCCR1B = _BV(CS10); /* no prescaler: a tick is a cycle */
    TIFR1 = _BV(TOV1) | _BV(OCF1A);
    TIMSK1 = _BV(TOIE1);
}

static void write_coils(uint8_t m, uint8_t pattern)
{
    volatile uint8_t *port = ports[m];
    uint8_t shift = shifts[m];
    *port = (*port & ~(uint8_t)(0x0F << shift)) | (uint8_t)(pattern << shift);
}

/* Load queue[head] as the stepping run. Interrupts off. */
static void start_run(struct motor *mo)
{
    struct run *run = &mo->queue[mo->head];
    mo->stepping = 1; /* tail is 0: the run before it was finished or dropped */
    mo->confirms = 0;
    mo->left = run->count;
    mo->next = run->first;
    mo->interval = run->interval;
    mo->add = run->add;
}

/* The motor's first n runs end now (the stepping one among them); a run
 * queued after them starts, or with none the coils are released after the
 * idle time. Interrupts off. */
static void drop_runs(struct motor *mo, uint8_t n, uint32_t now)
{
    news = 1;
    mo->done += n; /* the runs stopped count as finished */
    mo->head = (mo->head + n) & (QUEUE_DEPTH - 1);
    mo->len -= n;
    mo->stepping = 0;
    mo->tail = 0;
    mo->confirms = 0;
    mo->left = 0;
    mo->stop_armed = 0;
    if (mo->len) {
        start_run(mo); /* queued after the stop: it goes on from here */
        return;
    }
    if (mo->held)
        mo->next = ((int32_t)(mo->last + idle_ticks - now) > 0) ? mo->last + idle_ticks : now;
}

/* The motor stops now: its queue is emptied. Interrupts off. */
static void stop_motor(struct motor *mo, uint32_t now)
{
    drop_runs(mo, mo->len, now);
}

static uint8_t pressed(const struct motor *mo)
{
    return mo->switch_mask && (*mo->switch_pin & mo->switch_mask) == mo->switch_active;
}

/* A homing run found its switch pressed: its chunks end now (up to the one
 * marked RUN_HOME_END), the step counter is kept for the report. An armed
 * stop_at still ends the runs it ends, fewer by those. Interrupts off. */
static void stop_at_switch(struct motor *mo, uint32_t now)
{
    uint8_t n = 0;
    while (n < mo->len) {
        uint8_t flags = mo->queue[(mo->head + n) & (QUEUE_DEPTH - 1)].flags;
        if (!(flags & RUN_HOME))
            break;
        n++;
        if (flags & RUN_HOME_END)
            break;
    }
    uint8_t armed = mo->stop_armed, runs = mo->stop_runs;
    drop_runs(mo, n, now);
    if (armed && runs > n) {
        mo->stop_armed = 1;
        mo->stop_runs = runs - n;
    } else if (armed) {
        mo->stopped = 1; /* the runs it was to end are over */
    }
    mo->at_switch = 1;
    mo->home_over = 1;
    mo->switch_steps = mo->steps;
}

/* The stepping run's last step is made (and its tail read): the next one
 * starts, or with none the coils are released after the idle time.
 * Interrupts off. */
static inline __attribute__((always_inline)) void finish_run(struct motor *mo)
{
    mo->done++;
    news = 1;
    mo->head = (mo->head + 1) & (QUEUE_DEPTH - 1);
    mo->len--;
    mo->stepping = 0;
    mo->tail = 0;
    if (mo->stop_armed && --mo->stop_runs == 0) {
        /* the runs it ends ran out before its count: stopped all the same */
        mo->stop_armed = 0;
        mo->stopped = 1;
    }
    if (mo->len)
        start_run(mo);
    else
        mo->next = mo->last + idle_ticks;
}

/* Ticks ahead a compare must be set to fire: nearer, it could pass before
 * OCR1A is written, and then fire only a whole timer period (4 ms) late. */
#define COMPARE_MARGIN 48

/* Re-arm compare A for the earliest event. Interrupts off. */
static void arm(void)
{
    uint8_t found = 0;
    uint32_t now = now_locked();
    int32_t best = 0;
    for (uint8_t m = 0; m < MOTORS; m++) {
        struct motor *mo = &motors[m];
        if (!mo->stepping && !(mo->held && idle_ticks && mo->len == 0))
            continue;
        int32_t wait = (int32_t)(mo->next - now);
        if (!found || wait < best) {
            best = wait;
            found = 1;
        }
    }
    timer_armed = found;
    if (!found) {
        TIMSK1 &= ~_BV(OCIE1A);
        return;
    }
    timer_next = now + (uint32_t)best;
    OCR1A = (uint16_t)timer_next;
    /* a stale compare flag only makes the interrupt look, and return */
    TIMSK1 |= _BV(OCIE1A);
    /* Too close for the compare to be set in time: have it fire a little
     * later, when the event is due (the interrupt runs what is due). */
    if ((int32_t)(timer_next - now_locked()) < COMPARE_MARGIN)
        OCR1A = (uint16_t)(now_locked() + COMPARE_MARGIN);
}

/* An event at t is new: the timer fires for it if it is the earliest (the
 * whole scan of arm() is not needed for that). Interrupts off. */
static void arm_for(uint32_t t)
{
    if (timer_armed && (int32_t)(t - timer_next) >= 0)
        return;
    uint32_t now = now_locked();
    timer_armed = 1;
    timer_next = t;
    OCR1A = (uint16_t)t;
    TIMSK1 |= _BV(OCIE1A);
    if ((int32_t)(t - now) < COMPARE_MARGIN)
        OCR1A = (uint16_t)(now_locked() + COMPARE_MARGIN);
}

/* Everything due by now. Interrupts off. */
static void run_events(uint32_t now)
{
    for (uint8_t m = 0; m < MOTORS; m++) {
        struct motor *mo = &motors[m];
        if ((int32_t)(mo->next - now) > 0)
            continue;
        if (mo->stepping) {
            struct run *run = &mo->queue[mo->head];
            /* once: the coil write below may alias anything (a char pointer) */
            uint8_t flags = run->flags;
            if (flags & RUN_HOME) {
                if (pressed(mo)) {
                    if (mo->confirms < SWITCH_CONFIRMS) {
                        /* read it again shortly, the step waiting */
                        mo->confirms++;
                        mo->next = now + CONFIRM_TICKS;
                        continue;
                    }
                    stop_at_switch(mo, now); /* no step more */
                    continue;
                }
                /* a spike: the step is made now (mo->next is this read's
                 * tick), the rest of the run at its intervals after it */
                mo->confirms = 0;
                if (mo->tail) {
                    finish_run(mo); /* read once more after its last step: released */
                    continue;
                }
            }
            uint8_t forward = flags & RUN_DIR;
            mo->phase = (mo->phase + (forward ? 1 : 7)) & 7;
            write_coils(m, PHASES[mo->phase]);
            mo->held = 1;
            mo->steps++;
            mo->position += forward ? 1 : -1;
            mo->last = mo->next;
            if (mo->stop_armed && mo->steps == mo->stop_at) {
                drop_runs(mo, mo->stop_runs, now);
                mo->stopped = 1;
                continue;
            }
            if (--mo->left) {
                mo->next += mo->interval;
                mo->interval += (int32_t)mo->add;
                continue;
            }
            if (flags & RUN_HOME_END) {
                /* where the next step would be: the switch is read there */
                mo->tail = 1;
                mo->next += mo->interval >= MIN_INTERVAL ? mo->interval : MIN_INTERVAL;
                continue;
            }
            finish_run(mo);
        } else if (mo->held && idle_ticks && mo->len == 0) {
            write_coils(m, 0);
            mo->held = 0;
        }
    }
}

ISR(TIMER1_COMPA_vect)
{
    uint32_t now = now_locked();
    if ((int32_t)(now - timer_next) < 0)
        return; /* the low bits matched, a period (or more) early */
    for (;;) {
        run_events(now);
        arm();
        if (!timer_armed || (int32_t)(timer_next - now_locked()) > 40)
            return;
        /* The next event is a few cycles away: wait for it here. */
        while ((int32_t)(timer_next - (now = now_locked())) > 0)
            ;
    }
}

void motors_init(void)
{
    for (uint8_t m = 0; m < MOTORS; m++) {
        *ddrs[m] |= (uint8_t)(0x0F << shifts[m]);
        write_coils(m, 0);
    }
}

/* Every interval of a run (interval + j * add, j = 0 .. count - 2) is within
 * MIN_INTERVAL .. MAX_INTERVAL: they change linearly, so the first and the
 * last say it. */
static uint8_t intervals_ok(uint32_t interval, uint16_t count, int16_t add)
{
    if (count < 2)
        return 1;
    if (interval < MIN_INTERVAL || interval > MAX_INTERVAL)
        return 0;
    int64_t last = (int64_t)interval + (int64_t)(int32_t)(count - 2) * add;
    return last >= MIN_INTERVAL && last <= MAX_INTERVAL;
}

uint8_t motors_queue(uint8_t m, uint32_t first, uint32_t interval, uint16_t count,
                     int16_t add, uint8_t flags)
{
    if (m >= MOTORS || count == 0 || !intervals_ok(interval, count, add))
        return FAULT_BAD_RUN;
    uint8_t sreg = SREG;
    cli();
    struct motor *mo = &motors[m];
    uint8_t fault = FAULT_NONE;
    if (flags & RUN_HOME_START)
        mo->home_over = 0;
    if ((flags & RUN_HOME) && mo->home_over) {
        mo->done++; /* its homing run ended at the switch: finished */
        news = 1;
    } else if (mo->len >= QUEUE_DEPTH) {
        fault = FAULT_QUEUE_FULL;
    } else if (mo->len == 0 && (int32_t)(first - now_locked()) < 0) {
        fault = FAULT_LATE;
    } else {
        struct run *run = &mo->queue[(mo->head + mo->len) & (QUEUE_DEPTH - 1)];
        run->first = first;
        run->interval = interval;
        run->count = count;
        run->add = add;
        run->flags = flags & (RUN_DIR | RUN_HOME | RUN_HOME_END | RUN_HOME_START);
        if (mo->len++ == 0) {
            start_run(mo);
            arm_for(first);
        }
    }
    SREG = sreg;
    return fault;
}

void motors_stop_all(void)
{
    uint8_t sreg = SREG;
    cli();
    uint32_t now = now_locked();
    for (uint8_t m = 0; m < MOTORS; m++)
        stop_motor(&motors[m], now);
    arm();
    SREG = sreg;
}

void motors_stop_at(uint8_t m, uint32_t steps, uint8_t tag)
{
    if (m >= MOTORS)
        return;
    uint8_t sreg = SREG;
    cli();
    struct motor *mo = &motors[m];
    mo->stop_tag = tag;
    if (mo->len == 0 || (int32_t)(mo->steps - steps) >= 0) {
        stop_motor(mo, now_locked());
        mo->stopped = 1;
        arm();
    } else {
        /* It ends the runs queued so far; those queued after it go on. */
        mo->stop_at = steps;
        mo->stop_armed = 1;
        mo->stop_runs = mo->len;
    }
    SREG = sreg;
}

uint8_t motors_stopped(uint8_t m, uint8_t *tag)
{
    uint8_t sreg = SREG;
    cli();
    uint8_t stopped = motors[m].stopped;
    *tag = motors[m].stop_tag;
    motors[m].stopped = 0;
    SREG = sreg;
    return stopped;
}

void motors_reset(void)
{
    uint8_t sreg = SREG;
    cli();
    for (uint8_t m = 0; m < MOTORS; m++) {
        struct motor *mo = &motors[m];
        write_coils(m, 0);
        /* The phase is where the rotor is, not a counter: the next step is
         * from it, or the first pattern would pull the rotor up to four
         * half-steps that no counter sees. */
        uint8_t phase = mo->phase;
        *mo = (struct motor){0};
        mo->phase = phase;
    }
    arm();
    SREG = sreg;
}

void motors_set_idle(uint32_t ticks)
{
    uint8_t sreg = SREG;
    cli();
    idle_ticks = ticks;
    uint32_t now = now_locked();
    for (uint8_t m = 0; m < MOTORS; m++) {
        struct motor *mo = &motors[m];
        if (mo->len == 0 && mo->held) {
            mo->next = mo->last + ticks;
            if ((int32_t)(mo->next - now) < 0)
                mo->next = now;
        }
    }
    arm();
    SREG = sreg;
}

uint8_t motors_busy(void)
{
    uint8_t busy = 0;
    uint8_t sreg = SREG;
    cli();
    for (uint8_t m = 0; m < MOTORS; m++)
        busy |= motors[m].len;
    SREG = sreg;
    return busy != 0;
}

void motors_report(uint8_t m, struct motor_report *out)
{
    uint8_t sreg = SREG;
    cli();
    out->steps = motors[m].steps;
    out->position = motors[m].position;
    out->done = motors[m].done;
    out->queued = motors[m].len;
    SREG = sreg;
}

uint8_t motors_set_switch(uint8_t m, uint8_t port, uint8_t bit, uint8_t flags)
{
    if (m >= MOTORS)
        return 0;
    struct motor *mo = &motors[m];
    uint8_t sreg = SREG;
    cli();
    mo->switch_mask = 0;
    SREG = sreg;
    volatile uint8_t *pin = 0;
    for (uint8_t i = 0; i < sizeof(switch_ports) - 1; i++)
        if ((uint8_t)switch_ports[i] == port)
            pin = switch_regs[i];
    if (!pin || bit > 7)
        return 0;
    uint8_t mask = (uint8_t)(1 << bit);
    if (pin == SERIAL_PIN_REG && (mask & SERIAL_PIN_MASK))
        return 0;
    /* PINx, DDRx, PORTx are consecutive on every port of both MCUs */
    volatile uint8_t *ddr = pin + 1, *out = pin + 2;
    for (uint8_t c = 0; c < MOTORS; c++)
        if (out == ports[c] && ((0x0F << shifts[c]) & mask))
            return 0;
    sreg = SREG;
    cli();
    *ddr &= (uint8_t)~mask; /* an input */
    if (flags & SWITCH_PULL_UP)
        *out |= mask;
    else
        *out &= (uint8_t)~mask;
    mo->switch_pin = pin;
    mo->switch_active = (flags & SWITCH_ACTIVE_HIGH) ? mask : 0;
    mo->switch_mask = mask;
    SREG = sreg;
    return 1;
}

uint8_t motors_switch_state(uint8_t m)
{
    if (m >= MOTORS || !motors[m].switch_mask)
        return SWITCH_NONE;
    return pressed(&motors[m]) ? SWITCH_PRESSED : SWITCH_RELEASED;
}

uint8_t motors_at_switch(uint8_t m, uint32_t *steps)
{
    if (!motors[m].at_switch)
        return 0; /* the common case, without a critical section */
    uint8_t sreg = SREG;
    cli();
    uint8_t hit = motors[m].at_switch;
    *steps = motors[m].switch_steps;
    motors[m].at_switch = 0;
    SREG = sreg;
    return hit;
}
