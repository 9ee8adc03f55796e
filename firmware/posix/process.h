/* What the two POSIX programs around the firmware share (host/hal_host.c, sim/harness.c): the UART's
 * terminal, option values, and the signals (SIGUSR1: power cycle; SIGTERM/SIGINT: stop). */
#ifndef DOME_POSIX_PROCESS_H
#define DOME_POSIX_PROCESS_H

#include <signal.h>
#include <stddef.h>

/* set by the signal handlers that posix_signals installs; the main loop reads and clears them */
extern volatile sig_atomic_t posix_power_cycle, posix_stop;

/* `program`'s usage line, printed after the reason by posix_usage (exit status 2) */
void posix_set_usage(const char *program, const char *usage_line);
void posix_usage(const char *why);

/* a whole number low..high given for option `what`, else the usage with the reason */
unsigned long posix_number(const char *text, unsigned long low, unsigned long high, const char *what);
/* a name for option `what` copied into dst (room for max + 1 bytes): at most max characters, no ' ', '*', '=' */
void posix_name(char *dst, size_t max, const char *text, const char *what);

/* the terminal at `path` (a pseudo-terminal's slave), or a new pseudo-terminal whose path goes to stdout as
 * "P <path>"; raw mode at 115200 baud; exits 2 with one line when it cannot be opened */
int posix_open_uart(const char *path);
/* handlers for SIGUSR1, SIGTERM and SIGINT; SIGPIPE ignored */
void posix_signals(void);

#endif
