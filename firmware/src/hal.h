/* The hardware interface of the dome controller: everything the portable core
 * (dome.c) needs from a board. One implementation per target: host/hal_host.c
 * (POSIX, UART = pseudo-terminal) and avr/hal_avr.c (ATmega2560, TPIC6B595 chain). */
#ifndef DOME_HAL_H
#define DOME_HAL_H

#include <stdint.h>

/* Channels and lines of the board, fixed at build time (Makefile: -D...). */
#ifndef DOME_LIGHT_CHANNELS
#define DOME_LIGHT_CHANNELS 160
#endif
#ifndef DOME_SHUTTER_LINES
#define DOME_SHUTTER_LINES 16
#endif

/* Configuration of one dome, kept by the board (host: command line; AVR: EEPROM). */
#define DOME_NAME_MAX 16
struct dome_config {
    char dome_id[DOME_NAME_MAX + 1]; /* HELLO dome=, a token */
    char layout[DOME_NAME_MAX + 1];  /* HELLO layout=, "" when not reported */
    uint16_t n_lights;               /* 1..DOME_LIGHT_CHANNELS; light i is LED channel i */
    uint16_t n_cameras;              /* 1..; camera c is on shutter line dome_shutter_line(c) */
    uint32_t watchdog_ms;            /* a light switched on by LIGHT goes off after this long */
};

/* Monotonic clocks since boot; both wrap (uint32), the core only uses differences. */
uint32_t hal_millis(void);
uint32_t hal_micros(void);

/* UART: one received byte (0..255) or -1 when none is waiting; write bytes (may block until sent). */
int hal_uart_getc(void);
void hal_uart_write(const char *data, uint16_t n);

/* LED driver outputs: bit (i % 8) of bits[i / 8] is channel i; DOME_LIGHT_CHANNELS channels. */
void hal_lights_write(const uint8_t *bits);
/* Shutter lines (opto-couplers, closed = pressed): bit (i % 8) of bits[i / 8] is line i;
 * DOME_SHUTTER_LINES lines. */
void hal_shutters_write(const uint8_t *bits);

/* Wait for the next event (a byte, a clock tick); may return at once. */
void hal_idle(void);
/* Reboot the board; the core is started again from dome_init. Does not return on a microcontroller. */
void hal_reboot(void);
/* The dome's configuration, read once at boot. */
const struct dome_config *hal_config(void);

#endif
