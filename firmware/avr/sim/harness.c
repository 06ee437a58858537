/* halfstep-sim: runs the halfstep AVR firmware in simavr, its UART on a pty.
 *
 *   halfstep-sim [options] FIRMWARE.elf
 *     --mcu NAME       atmega2560 (default) or atmega328p
 *     --pty PATH       a symlink to the pty the firmware's UART is on
 *     --log PATH       every change of a motor port: "<cycle> <port> <value hex>"
 *     --ports LETTERS  the ports logged (default: ACL, the Mega's motor ports)
 *     --speed X        1: simulated time follows the wall clock (default);
 *                      0: as fast as the host can
 *     --switch M,PIN,AT,SIDE
 *                      a switch on motor M's axis: input PIN (such as E4, port
 *                      E bit 4) reads low (pressed, a switch to GND) while the
 *                      motor's position, counted from its coil patterns, is
 *                      AT or beyond on SIDE (L: at or below, R: at or above),
 *                      high otherwise (Mega motors only; up to six)
 *     --control        lockstep: commands on stdin, one a line:
 *                        run CYCLE BYTES   take BYTES bytes in all from the pty
 *                                          (waiting for them), then run until
 *                                          CYCLE; answers "at CYCLE OUT", OUT
 *                                          the bytes sent to the pty so far
 *                        pin CYCLE PIN LEVEL
 *                                          input PIN (E4) reads LEVEL (0 or 1)
 *                                          from CYCLE on (at once if past);
 *                                          answers "ok"
 *                        quit
 *
 * Bytes the host writes to the pty enter the UART at its baud rate (simavr
 * times them from UBRR); bytes the firmware sends are written to the pty as
 * they leave. The clock of the log is the AVR's cycle count since reset.
 *
 * Copyright (c) the halfstep developers. MIT licence (see LICENSE).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_ioport.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_cycle_timers.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_irq.h>

static avr_t *avr;
static int master = -1;
static FILE *log_file;
static int uart_xoff;
static unsigned char pending[1 << 16]; /* bytes the host wrote, not yet on the wire */
static size_t pending_len;
static unsigned long long bytes_in, bytes_out;
static avr_irq_t *uart_input;

/* Mega: motor n's coils, (port index, shift) (firmware/avr/board.h). */
static const int COIL_PORT[6] = {0, 0, 2, 2, 11, 11};
static const int COIL_SHIFT[6] = {0, 4, 0, 4, 0, 4};
static const unsigned char PHASES[8] = {0x1, 0x3, 0x2, 0x6, 0x4, 0xC, 0x8, 0x9};

struct axis_switch {
    int motor, port, bit, side, level;
    long long at;
    avr_irq_t *irq;
};
static struct axis_switch axis_switches[6];
static int axis_switch_count;
static long long positions[6];
static int phases[6];

struct pin_change {
    avr_irq_t *irq;
    int port, bit, level;
};
/* The level the outside drives on each input pin (-1: none). simavr lets
 * a write of the port's pull-up bit set the pin's level; a switch to GND
 * wins over a pull-up, so the level is put back after each instruction that
 * changed it (hold_levels). */
struct held {
    int port, bit, level;
    avr_irq_t *irq;
};
static struct held held[16];
static int driven; /* pins with a level */

static void drive(int port, int bit, avr_irq_t *irq, int level)
{
    int k = 0;
    while (k < driven && (held[k].port != port || held[k].bit != bit))
        k++;
    if (k == driven && driven < 16)
        driven++;
    if (k < driven)
        held[k] = (struct held){port, bit, level, irq};
    avr_raise_irq(irq, (uint32_t)level);
}

/* The PIN register's address of port A..L (the same on the Uno's B, C, D). */
static unsigned pin_address(int port)
{
    return port < 7 ? 0x20u + 3u * (unsigned)port : 0x100u + 3u * (unsigned)(port - 7 - (port > 8));
}

static void hold_levels(void)
{
    for (int k = 0; k < driven; k++) {
        struct held *h = &held[k];
        if (((avr->data[pin_address(h->port)] >> h->bit) & 1) == h->level)
            continue;
        /* the irq keeps its value and ignores the same one again: the
         * other first (no cycle passes between the two) */
        avr_raise_irq(h->irq, (uint32_t)!h->level);
        avr_raise_irq(h->irq, (uint32_t)h->level);
    }
}
static struct pin_change pin_changes[64];
static int pin_change_count;

static void die(const char *what)
{
    fprintf(stderr, "halfstep-sim: %s: %s\n", what, strerror(errno));
    exit(2);
}

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    unsigned char byte = (unsigned char)value;
    bytes_out++;
    for (int tries = 0; write(master, &byte, 1) < 0; tries++) {
        if ((errno != EAGAIN && errno != EINTR) || tries > 100)
            return; /* nobody reads the pty: the byte is lost, as on a wire */
        struct pollfd p = {master, POLLOUT, 0};
        poll(&p, 1, 10);
    }
}

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)value, (void)param;
    uart_xoff = 0;
}

static void on_xoff(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)value, (void)param;
    uart_xoff = 1;
}

/* The motors on this port moved: their positions, and the switches they press. */
static void track_axes(int port, uint32_t value)
{
    for (int m = 0; m < 6; m++) {
        if (COIL_PORT[m] != port)
            continue;
        int nibble = (int)(value >> COIL_SHIFT[m]) & 0xF;
        for (int i = 0; i < 8; i++) {
            if (PHASES[i] != nibble || i == phases[m])
                continue;
            int delta = (i - phases[m] + 8) % 8;
            positions[m] += delta == 1 ? 1 : delta == 7 ? -1 : 0;
            phases[m] = i;
        }
    }
    for (int k = 0; k < axis_switch_count; k++) {
        struct axis_switch *sw = &axis_switches[k];
        long long pos = positions[sw->motor];
        int pressed = sw->side < 0 ? pos <= sw->at : pos >= sw->at;
        if (sw->level != !pressed) {
            sw->level = !pressed;
            drive(sw->port - 'A', sw->bit, sw->irq, sw->level);
        }
    }
}

static void on_port(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    static int last[26];
    int port = (int)(intptr_t)param;
    if (last[port] == (int)(value & 0xFF) + 1)
        return;
    last[port] = (int)(value & 0xFF) + 1;
    if (axis_switch_count)
        track_axes(port, value);
    fprintf(log_file, "%llu %c %02x\n", (unsigned long long)avr->cycle, 'A' + port,
            value & 0xFF);
}

static void no_sleep(avr_t *a, avr_cycle_count_t how_long)
{
    (void)a, (void)how_long; /* time is ours: the loop paces it, or nothing does */
}

/* Bytes waiting on the pty, appended to pending; blocks up to timeout_ms. */
static void read_pty(int timeout_ms)
{
    struct pollfd p = {master, POLLIN, 0};
    if (poll(&p, 1, timeout_ms) <= 0 || !(p.revents & POLLIN))
        return;
    ssize_t n = read(master, pending + pending_len, sizeof(pending) - pending_len);
    if (n > 0) {
        pending_len += (size_t)n;
        bytes_in += (unsigned long long)n;
    }
}

/* The cycles a byte takes on the wire (10 bits) at the baud rate the
 * firmware set (UBRR0 and U2X0: the same addresses on both MCUs). */
static avr_cycle_count_t byte_cycles(void)
{
    unsigned ubrr = avr->data[0xC4] | (avr->data[0xC5] & 0x0F) << 8;
    unsigned divisor = (avr->data[0xC0] & 0x02) ? 8 : 16;
    return (avr_cycle_count_t)10 * divisor * (ubrr + 1);
}

static avr_cycle_count_t wake(avr_t *a, avr_cycle_count_t when, void *param);

/* One byte into the UART each byte time, as a wire delivers them, and none
 * while simavr says XOFF: its input FIFO (64 bytes) drops what comes when
 * it is full, and it drains a little slower than the harness's byte time
 * (a long burst, such as a window retransmitted, filled it and lost bytes).
 * A timer wakes a sleeping AVR for the next. */
static void feed_uart(void)
{
    static avr_cycle_count_t next_feed;
    if (!pending_len || uart_xoff || avr->cycle < next_feed)
        return;
    avr_raise_irq(uart_input, pending[0]);
    memmove(pending, pending + 1, --pending_len);
    next_feed = avr->cycle + byte_cycles();
    if (pending_len)
        avr_cycle_timer_register(avr, byte_cycles(), wake, &next_feed);
}

static int step(void)
{
    if (driven)
        hold_levels();
    int state = avr_run(avr);
    if (state == cpu_Done || state == cpu_Crashed) {
        fprintf(stderr, "halfstep-sim: the firmware stopped (state %d) at cycle %llu\n",
                state, (unsigned long long)avr->cycle);
        return -1;
    }
    return 0;
}

/* A cycle timer that does nothing: a sleeping AVR skips ahead to the next
 * timer, so one at the target makes a run stop exactly there. simavr keeps
 * one timer per (callback, param): each use has a param of its own. */
static avr_cycle_count_t wake(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)a, (void)when, (void)param;
    return 0;
}

static double wall(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + (double)t.tv_nsec * 1e-9;
}

static void open_pty(const char *link)
{
    int slave;
    char name[256];
    if (openpty(&master, &slave, name, NULL, NULL) < 0)
        die("openpty");
    struct termios t;
    tcgetattr(slave, &t);
    cfmakeraw(&t);
    tcsetattr(slave, TCSANOW, &t);
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    unlink(link);
    if (symlink(name, link) < 0)
        die(link);
    /* the slave stays open here, so the pty lives while hosts come and go */
}

/* "E4": port E's bit 4, as an input's irq (NULL: no such pin). */
static avr_irq_t *pin_irq(const char *name)
{
    if (name[0] < 'A' || name[0] > 'Z' || name[1] < '0' || name[1] > '7' || name[2])
        return NULL;
    if (!name[0] || name[1] < '0' || name[1] > '7' || name[2])
        return NULL;
    return avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(name[0]), IOPORT_IRQ_PIN0 + name[1] - '0');
}

static avr_cycle_count_t apply_pin(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)a, (void)when;
    struct pin_change *change = param;
    drive(change->port, change->bit, change->irq, change->level);
    return 0;
}

static void schedule_pin(unsigned long long cycle, const char *name, int level)
{
    avr_irq_t *irq = pin_irq(name);
    if (!irq || pin_change_count == 64) {
        fprintf(stdout, "error: no pin %s (or too many changes)\n", name);
        return;
    }
    struct pin_change *change = &pin_changes[pin_change_count++];
    change->irq = irq;
    change->port = name[0] - 'A';
    change->bit = name[1] - '0';
    change->level = level;
    if (cycle <= avr->cycle)
        apply_pin(avr, avr->cycle, change);
    else
        avr_cycle_timer_register(avr, cycle - avr->cycle, apply_pin, change);
    fprintf(stdout, "ok\n");
}

static int control_loop(void)
{
    char line[128];
    while (fgets(line, sizeof(line), stdin)) {
        unsigned long long cycle, want;
        char name[8];
        int level;
        if (strncmp(line, "quit", 4) == 0)
            return 0;
        if (sscanf(line, "pin %llu %7s %d", &cycle, name, &level) == 3) {
            schedule_pin(cycle, name, level);
            fflush(stdout);
            continue;
        }
        if (sscanf(line, "run %llu %llu", &cycle, &want) != 2) {
            fprintf(stdout, "error: %s", line);
            fflush(stdout);
            continue;
        }
        while (bytes_in < want)
            read_pty(1000);
        if (cycle > avr->cycle)
            avr_cycle_timer_register(avr, cycle - avr->cycle, wake, &bytes_in);
        while (avr->cycle < cycle) {
            feed_uart();
            if (step() < 0)
                return 1;
        }
        fprintf(log_file, "# at %llu\n", (unsigned long long)avr->cycle);
        fflush(log_file);
        fprintf(stdout, "at %llu %llu\n", (unsigned long long)avr->cycle, bytes_out);
        fflush(stdout);
    }
    return 0;
}

static int free_loop(double speed)
{
    double start = wall();
    unsigned long long next_check = 0;
    for (;;) {
        if (avr->cycle >= next_check) {
            next_check = avr->cycle + 1600; /* every 100 us of simulated time */
            avr_cycle_timer_register(avr, 1600, wake, &bytes_out);
            read_pty(0);
            fflush(log_file);
            if (speed > 0) {
                double ahead = (double)avr->cycle / avr->frequency / speed - (wall() - start);
                if (ahead > 0.0005)
                    usleep((useconds_t)(ahead * 1e6));
            }
        }
        feed_uart();
        if (step() < 0)
            return 1;
    }
}

int main(int argc, char **argv)
{
    const char *mcu = "atmega2560", *pty_link = NULL, *log_path = "/dev/null";
    const char *ports = NULL, *elf = NULL;
    double speed = 1.0;
    int control = 0;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--mcu") && i + 1 < argc)
            mcu = argv[++i];
        else if (!strcmp(argv[i], "--pty") && i + 1 < argc)
            pty_link = argv[++i];
        else if (!strcmp(argv[i], "--log") && i + 1 < argc)
            log_path = argv[++i];
        else if (!strcmp(argv[i], "--ports") && i + 1 < argc)
            ports = argv[++i];
        else if (!strcmp(argv[i], "--speed") && i + 1 < argc)
            speed = atof(argv[++i]);
        else if (!strcmp(argv[i], "--switch") && i + 1 < argc && axis_switch_count < 6) {
            struct axis_switch *sw = &axis_switches[axis_switch_count++];
            char pin[8], side;
            if (sscanf(argv[++i], "%d,%7[^,],%lld,%c", &sw->motor, pin, &sw->at, &side) != 4
                || sw->motor < 0 || sw->motor > 5 || (side != 'L' && side != 'R')
                || strlen(pin) != 2) {
                fprintf(stderr, "halfstep-sim: --switch M,PIN,AT,SIDE: got %s\n", argv[i]);
                return 2;
            }
            sw->port = pin[0];
            sw->bit = pin[1] - '0';
            sw->side = side == 'L' ? -1 : 1;
            sw->level = -1;
        } else if (!strcmp(argv[i], "--control"))
            control = 1;
        else if (argv[i][0] != '-' && !elf)
            elf = argv[i];
        else {
            fprintf(stderr, "usage: halfstep-sim [--mcu NAME] [--pty PATH] [--log PATH] "
                            "[--ports LETTERS] [--speed X] [--control] FIRMWARE.elf\n");
            return 2;
        }
    }
    if (!elf || !pty_link) {
        fprintf(stderr, "halfstep-sim: a firmware ELF and --pty PATH are needed\n");
        return 2;
    }
    if (!ports)
        ports = strcmp(mcu, "atmega328p") ? "ACL" : "BCD";
    elf_firmware_t firmware;
    memset(&firmware, 0, sizeof(firmware));
    if (elf_read_firmware(elf, &firmware) != 0) {
        fprintf(stderr, "halfstep-sim: cannot read %s\n", elf);
        return 2;
    }
    avr = avr_make_mcu_by_name(mcu);
    if (!avr) {
        fprintf(stderr, "halfstep-sim: simavr has no MCU %s\n", mcu);
        return 2;
    }
    avr_init(avr);
    firmware.frequency = 16000000;
    avr->frequency = 16000000;
    avr_load_firmware(avr, &firmware);
    avr->sleep = no_sleep;
    avr->log = 0;
    log_file = fopen(log_path, "w");
    if (!log_file)
        die(log_path);
    open_pty(pty_link);

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            on_uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            on_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            on_xoff, NULL);
    for (const char *p = ports; *p; p++) {
        avr_irq_t *irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(*p), IOPORT_IRQ_PIN_ALL);
        if (!irq) {
            fprintf(stderr, "halfstep-sim: %s has no port %c\n", mcu, *p);
            return 2;
        }
        avr_irq_register_notify(irq, on_port, (void *)(intptr_t)(*p - 'A'));
    }
    for (int k = 0; k < axis_switch_count; k++) {
        struct axis_switch *sw = &axis_switches[k];
        char name[3] = {(char)sw->port, (char)('0' + sw->bit), 0};
        sw->irq = pin_irq(name);
        if (!sw->irq) {
            fprintf(stderr, "halfstep-sim: %s has no pin %s\n", mcu, name);
            return 2;
        }
        /* the motor's ports are watched for its position */
        int port = COIL_PORT[sw->motor];
        if (!strchr(ports, 'A' + port)) {
            fprintf(stderr, "halfstep-sim: --switch needs port %c logged\n", 'A' + port);
            return 2;
        }
    }
    if (axis_switch_count)
        track_axes(-1, 0); /* the switches' levels at the start */
    setvbuf(log_file, NULL, _IOFBF, 1 << 16);
    fprintf(stdout, "ready %s\n", pty_link);
    fflush(stdout);
    return control ? control_loop() : free_loop(speed);
}
