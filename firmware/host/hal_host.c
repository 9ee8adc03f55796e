/* The host build: the controller as a POSIX process. The UART is a terminal (a pseudo-terminal,
 * given with --uart or created and printed as "P <path>"); the LED driver outputs and shutter
 * lines are written to stdout as they change ("L <us> <hex>", "S <us> <hex>": microseconds since
 * start, bytes of the bit maps in order). SIGUSR1 is a power cycle; SIGTERM or SIGINT ends it. */
#define _XOPEN_SOURCE 700
#define _DEFAULT_SOURCE
#include <errno.h>
#include <poll.h>
#include <stdio.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "../posix/process.h"
#include "../src/dome.h"
#include "../src/hal.h"

static struct dome_config config = {"btfdome-host", "", 151, 151, 30000};
static int uart = -1;
static struct timespec started;

static uint64_t elapsed_us(void)
{
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (uint64_t)(now.tv_sec - started.tv_sec) * 1000000u + (uint64_t)((now.tv_nsec - started.tv_nsec) / 1000);
}

uint32_t hal_millis(void) { return (uint32_t)(elapsed_us() / 1000u); }
uint32_t hal_micros(void) { return (uint32_t)elapsed_us(); }

int hal_uart_getc(void)
{
    unsigned char c;
    ssize_t n = read(uart, &c, 1);
    return n == 1 ? c : -1;
}

void hal_uart_write(const char *data, uint16_t n)
{
    while (n) {
        ssize_t w = write(uart, data, n);
        if (w < 0) {
            if (errno == EAGAIN || errno == EINTR) {
                struct pollfd p = {uart, POLLOUT, 0};
                poll(&p, 1, 10);
                continue;
            }
            return; /* nobody listens: a real UART sends into the void as well */
        }
        data += w;
        n = (uint16_t)(n - w);
    }
}

static void report(char kind, const uint8_t *bits, unsigned nbytes)
{
    char line[8 + 21 + 2 * DOME_LIGHT_CHANNELS / 8 + 2 * DOME_SHUTTER_LINES / 8 + 8];
    int pos = snprintf(line, sizeof line, "%c %llu ", kind, (unsigned long long)elapsed_us());
    for (unsigned i = 0; i < nbytes; i++)
        pos += snprintf(line + pos, sizeof line - (size_t)pos, "%02x", bits[i]);
    line[pos++] = '\n';
    if (write(STDOUT_FILENO, line, (size_t)pos) < 0)
        posix_stop = 1;
}

void hal_lights_write(const uint8_t *bits) { report('L', bits, (DOME_LIGHT_CHANNELS + 7) / 8); }
void hal_shutters_write(const uint8_t *bits) { report('S', bits, (DOME_SHUTTER_LINES + 7) / 8); }

void hal_idle(void)
{
    struct pollfd p = {uart, POLLIN, 0};
    poll(&p, 1, 1);
}

void hal_reboot(void)
{
    tcflush(uart, TCIFLUSH);
    dome_init();
}

const struct dome_config *hal_config(void) { return &config; }

int main(int argc, char **argv)
{
    const char *path = NULL;
    posix_set_usage("dome-host", "[--uart TTY] [--dome-id ID] [--layout NAME] [--lights N] [--cameras N] [--watchdog-ms MS]");
    for (int i = 1; i < argc; i += 2) {
        if (i + 1 >= argc)
            posix_usage("every option takes a value");
        const char *opt = argv[i], *val = argv[i + 1];
        if (!strcmp(opt, "--uart"))
            path = val;
        else if (!strcmp(opt, "--dome-id"))
            posix_name(config.dome_id, DOME_NAME_MAX, val, "--dome-id");
        else if (!strcmp(opt, "--layout"))
            posix_name(config.layout, DOME_NAME_MAX, val, "--layout");
        else if (!strcmp(opt, "--lights"))
            config.n_lights = (uint16_t)posix_number(val, 1, DOME_LIGHT_CHANNELS, "--lights");
        else if (!strcmp(opt, "--cameras"))
            config.n_cameras = (uint16_t)posix_number(val, 1, 65535, "--cameras");
        else if (!strcmp(opt, "--watchdog-ms"))
            config.watchdog_ms = (uint32_t)posix_number(val, 1, 3600000, "--watchdog-ms");
        else
            posix_usage("unknown option");
    }
    clock_gettime(CLOCK_MONOTONIC, &started);
    posix_signals();
    uart = posix_open_uart(path);
    dome_init();
    while (!posix_stop) {
        if (posix_power_cycle) {
            posix_power_cycle = 0;
            hal_reboot();
        }
        dome_poll();
        hal_idle();
    }
    uint8_t off[(DOME_LIGHT_CHANNELS + 7) / 8] = {0};
    hal_lights_write(off);
    return 0;
}
