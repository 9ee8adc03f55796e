/* The dome controller of docs/protocol.md (version 2), portable: all hardware behind hal.h. */
#ifndef DOME_DOME_H
#define DOME_DOME_H

#include <stdint.h>

#ifndef DOME_FW_VERSION
#define DOME_FW_VERSION "1.0.0"
#endif
/* Replies kept for repeated sequence numbers of one host session. */
#ifndef DOME_CACHE_SIZE
#define DOME_CACHE_SIZE 8
#endif
/* Longest exposure accepted, microseconds (10 s). */
#define DOME_MAX_EXPOSURE_US 10000000UL
/* From power-up (or reset) to the "! BOOT" event, milliseconds. */
#define DOME_BOOT_DELAY_MS 50

/* Start (or start again after a reset): all lights and shutters off, caches empty. */
void dome_init(void);
/* One pass of the main loop: read bytes, execute complete commands, run the watchdog. */
void dome_poll(void);
/* Shutter line of camera c: one line each when there are enough, else contiguous groups. */
uint16_t dome_shutter_line(uint16_t camera, uint16_t n_cameras);

#endif
