/* halfstep AVR firmware: the clock, the run queues and the step interrupt.
 *
 * Copyright (c) the halfstep developers. MIT licence (see LICENSE).
 */
#ifndef HALFSTEP_MOTORS_H
#define HALFSTEP_MOTORS_H

#include <stdint.h>

#include "board.h"

/* Faults: the firmware stops every motor and refuses runs until reinit. */
enum {
    FAULT_NONE = 0,
    FAULT_QUEUE_FULL = 1, /* a run for a motor whose queue is full */
    FAULT_DEADMAN = 2,    /* the host was silent longer than its dead man */
    FAULT_BAD_RUN = 3,    /* no such motor, no steps, or an interval out of bounds */
    FAULT_LATE = 4,       /* a run's first step was already past when it came */
};

/* A run's flags (queue_run's): its direction, and whether it is a homing
 * run, which the motor's switch ends (docs/firmware.md, "Homing"). */
enum {
    RUN_DIR = 1,      /* R: the phase goes forward */
    RUN_HOME = 2,     /* each step is made only if the switch reads released */
    RUN_HOME_END = 4, /* the homing run's last chunk: the switch is read once more after it */
    RUN_HOME_START = 8, /* its first chunk: the others of a run the switch ended are dropped */
};

/* What motors_switch_state() says of a motor's switch. */
enum {
    SWITCH_RELEASED = 0,
    SWITCH_PRESSED = 1,
    SWITCH_NONE = 2, /* none configured (or config_switch named a pin it cannot be on) */
};

/* config_switch's flags. */
enum {
    SWITCH_PULL_UP = 1,
    SWITCH_ACTIVE_HIGH = 2, /* pressed reads high (default: low, a switch to GND) */
};

struct motor_report {
    uint32_t steps; /* half-steps made since reset (wraps at 2^32) */
    int32_t position;
    uint8_t done; /* runs finished since reset, mod 256 */
    uint8_t queued; /* runs not yet finished, the one stepping included */
};

void clock_init(void);
uint32_t clock_now(void);
uint32_t clock_high(uint32_t low); /* bits 32..63 of the tick count at low */

void motors_init(void);
/* 0, or the FAULT_ the run is refused with (nothing then changes). */
uint8_t motors_queue(uint8_t motor, uint32_t first, uint32_t interval, uint16_t count,
                     int16_t add, uint8_t flags);
/* The motor's switch is bit `bit` of port `port` (a letter of SWITCH_PORTS);
 * 0 if it is no pin a switch may be on (no such pin, a coil, the serial
 * port): the motor then has no switch. A reset forgets it. */
uint8_t motors_set_switch(uint8_t motor, uint8_t port, uint8_t bit, uint8_t flags);
uint8_t motors_switch_state(uint8_t motor);
/* A homing run stopped at the switch since the last call: then the motor's
 * step counter when it did (the step its switch read pressed before is not
 * made). */
uint8_t motors_at_switch(uint8_t motor, uint32_t *steps);
void motors_stop_all(void); /* every motor stops now; coils released after idle */
/* Motor stops once it has made `steps` since reset, or at once if it has:
 * the runs queued before this call end there; those queued after it go on
 * (the host sends what follows a cut without waiting for it).
 * motors_stopped() then says so, once, with the tag. */
void motors_stop_at(uint8_t motor, uint32_t steps, uint8_t tag);
uint8_t motors_stopped(uint8_t motor, uint8_t *tag);
/* A run finished or a motor stopped since the last call: there is news. */
uint8_t motors_news(void);
/* The clock's upper half moved on since the last call (every 4.1 ms). */
uint8_t clock_wrapped(void);
void motors_reset(void);    /* stop, coils off, counters to 0 (phases kept) */
void motors_set_idle(uint32_t ticks); /* 0: coils stay on */
uint8_t motors_busy(void);  /* a motor steps or has runs queued */
void motors_report(uint8_t motor, struct motor_report *out);

#endif
