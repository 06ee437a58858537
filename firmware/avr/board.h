/* halfstep AVR firmware: what differs between the boards it runs on.
 *
 * Each motor is four coil lines (IN1..IN4 of a ULN2003 board) on one half
 * of an I/O port, so one write changes all four at the same cycle.
 *
 * Copyright (c) the halfstep developers. MIT licence (see LICENSE).
 */
#ifndef HALFSTEP_BOARD_H
#define HALFSTEP_BOARD_H

#include <avr/io.h>

#define CLOCK_HZ 16000000 /* both boards: a 16 MHz crystal, one tick a cycle */
#ifndef F_CPU
#define F_CPU 16000000UL
#endif

#ifndef BAUD
#define BAUD 250000 /* exact at 16 MHz (UBRR 3) */
#endif

#if defined(__AVR_ATmega2560__)
#define MCU_NAME "atmega2560"
#define MOTORS 6
/* Runs a motor: a ramp starts and ends with a run a step (13 bytes each). */
#define QUEUE_DEPTH 32
/* Arduino Mega: motor n's IN1..IN4 are these pins (docs/firmware.md). */
#define BOARD_PORTS {&PORTA, &PORTA, &PORTC, &PORTC, &PORTL, &PORTL}
#define BOARD_DDRS {&DDRA, &DDRA, &DDRC, &DDRC, &DDRL, &DDRL}
#define BOARD_SHIFTS {0, 4, 0, 4, 0, 4}
#define BOARD_PINS                                                              \
    "\"PIN_MOTOR0\":\"PA0,PA1,PA2,PA3 (D22,D23,D24,D25)\","                     \
    "\"PIN_MOTOR1\":\"PA4,PA5,PA6,PA7 (D26,D27,D28,D29)\","                     \
    "\"PIN_MOTOR2\":\"PC0,PC1,PC2,PC3 (D37,D36,D35,D34)\","                     \
    "\"PIN_MOTOR3\":\"PC4,PC5,PC6,PC7 (D33,D32,D31,D30)\","                     \
    "\"PIN_MOTOR4\":\"PL0,PL1,PL2,PL3 (D49,D48,D47,D46)\","                     \
    "\"PIN_MOTOR5\":\"PL4,PL5,PL6,PL7 (D45,D44,D43,D42)\","
/* Homing switches may be on any pin of these ports (config_switch names the
 * port by its letter), but a coil's or the serial port's (PE0, PE1). */
#define SWITCH_PORTS "ABCDEFGHJKL"
#define SWITCH_PIN_REGS                                                         \
    {&PINA, &PINB, &PINC, &PIND, &PINE, &PINF, &PING, &PINH, &PINJ, &PINK, &PINL}
#define SERIAL_PIN_REG (&PINE)
#define SERIAL_PIN_MASK 0x03
#define UART_UDR UDR0
#define UART_UCSRA UCSR0A
#define UART_UCSRB UCSR0B
#define UART_UCSRC UCSR0C
#define UART_UBRR UBRR0
#define UART_RX_vect USART0_RX_vect
#define UART_UDRE_vect USART0_UDRE_vect
#elif defined(__AVR_ATmega328P__)
#define MCU_NAME "atmega328p"
/* Uno/Nano: PD0/PD1 are the serial port; three whole port halves remain. */
#define MOTORS 3
#define QUEUE_DEPTH 16
#define BOARD_PORTS {&PORTD, &PORTB, &PORTC}
#define BOARD_DDRS {&DDRD, &DDRB, &DDRC}
#define BOARD_SHIFTS {4, 0, 0}
#define BOARD_PINS                                                              \
    "\"PIN_MOTOR0\":\"PD4,PD5,PD6,PD7 (D4,D5,D6,D7)\","                         \
    "\"PIN_MOTOR1\":\"PB0,PB1,PB2,PB3 (D8,D9,D10,D11)\","                       \
    "\"PIN_MOTOR2\":\"PC0,PC1,PC2,PC3 (A0,A1,A2,A3)\","
#define SWITCH_PORTS "BCD"
#define SWITCH_PIN_REGS {&PINB, &PINC, &PIND}
#define SERIAL_PIN_REG (&PIND)
#define SERIAL_PIN_MASK 0x03
#define UART_UDR UDR0
#define UART_UCSRA UCSR0A
#define UART_UCSRB UCSR0B
#define UART_UCSRC UCSR0C
#define UART_UBRR UBRR0
#define UART_RX_vect USART_RX_vect
#define UART_UDRE_vect USART_UDRE_vect
#else
#error "halfstep firmware: build for -mmcu=atmega2560 or -mmcu=atmega328p"
#endif

/* The shortest interval between two steps of one motor, in ticks (200 us:
 * 5,000 half-steps a second, five times a 28BYJ-48's ~1,000). With every
 * motor at it every step is still on time (at 1,600 six motors fall behind:
 * a step takes the interrupt ~370 cycles; docs/firmware.md, "Limits").
 */
#ifndef MIN_INTERVAL
#define MIN_INTERVAL 3200
#endif

/* The longest interval (2^31 - 1 ticks, 134 s): ticks are compared as
 * signed differences. A run's `add` is an int16 (Klipper's queue_step),
 * and every interval it makes stays within MIN_INTERVAL .. MAX_INTERVAL. */
#define MAX_INTERVAL 0x7FFFFFFFUL
#define MIN_ADD (-32768)
#define MAX_ADD 32767

#if QUEUE_DEPTH & (QUEUE_DEPTH - 1)
#error "QUEUE_DEPTH must be a power of two"
#endif

#endif
