/* The host build: the controller as a POSIX process. The UART is a terminal (a pseudo-terminal,
 * given with --uart or created and printed as "P <path>"); the LED driver outputs and shutter
 * lines are written to stdout as they change ("L <us> <hex>", "S <us> <hex>": microseconds since
 * start, bytes of the bit maps in order). SIGUSR1 is a power cycle; SIGTERM or SIGINT ends it. */
#define _XOPEN_SOURCE 700
#define _DEFAULT_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "../src/dome.h"
#include "../src/hal.h"

static struct dome_config config = {"btfdome-host", "", 151, 151, 30000};
static int uart = -1;
static struct timespec started;
static volatile sig_atomic_t power_cycle, stop;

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
        stop = 1;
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

static void on_signal(int sig)
{
    if (sig == SIGUSR1)
        power_cycle = 1;
    else
        stop = 1;
}

static void usage(const char *why)
{
    fprintf(stderr,
            "dome-host: %s\nusage: dome-host [--uart TTY] [--dome-id ID] [--layout NAME] [--lights N] "
            "[--cameras N] [--watchdog-ms MS]\n",
            why);
    exit(2);
}

static unsigned long number(const char *text, unsigned long low, unsigned long high, const char *what)
{
    char *end;
    errno = 0;
    unsigned long v = strtoul(text, &end, 10);
    if (errno || *end || end == text || v < low || v > high) {
        char why[96];
        snprintf(why, sizeof why, "%s must be a whole number %lu..%lu, got %s", what, low, high, text);
        usage(why);
    }
    return v;
}

static void name(char *dst, const char *text, const char *what)
{
    size_t n = strlen(text);
    if (n > DOME_NAME_MAX || strpbrk(text, " *=") != NULL) {
        char why[96];
        snprintf(why, sizeof why, "%s must be at most %d characters without spaces, '*' or '='", what,
                 DOME_NAME_MAX);
        usage(why);
    }
    memcpy(dst, text, n + 1);
}

static int open_uart(const char *path)
{
    int fd;
    if (path) {
        fd = open(path, O_RDWR | O_NOCTTY | O_NONBLOCK);
        if (fd < 0) {
            fprintf(stderr, "dome-host: cannot open %s: %s\n", path, strerror(errno));
            exit(2);
        }
    } else {
        fd = posix_openpt(O_RDWR | O_NOCTTY | O_NONBLOCK);
        if (fd < 0 || grantpt(fd) || unlockpt(fd)) {
            perror("dome-host: pseudo-terminal");
            exit(1);
        }
        printf("P %s\n", ptsname(fd));
        fflush(stdout);
    }
    struct termios t;
    if (tcgetattr(fd, &t) == 0) {
        cfmakeraw(&t);
        cfsetspeed(&t, B115200);
        tcsetattr(fd, TCSANOW, &t);
    }
    return fd;
}

int main(int argc, char **argv)
{
    const char *path = NULL;
    for (int i = 1; i < argc; i += 2) {
        if (i + 1 >= argc)
            usage("every option takes a value");
        const char *opt = argv[i], *val = argv[i + 1];
        if (!strcmp(opt, "--uart"))
            path = val;
        else if (!strcmp(opt, "--dome-id"))
            name(config.dome_id, val, "--dome-id");
        else if (!strcmp(opt, "--layout"))
            name(config.layout, val, "--layout");
        else if (!strcmp(opt, "--lights"))
            config.n_lights = (uint16_t)number(val, 1, DOME_LIGHT_CHANNELS, "--lights");
        else if (!strcmp(opt, "--cameras"))
            config.n_cameras = (uint16_t)number(val, 1, 65535, "--cameras");
        else if (!strcmp(opt, "--watchdog-ms"))
            config.watchdog_ms = (uint32_t)number(val, 1, 3600000, "--watchdog-ms");
        else
            usage("unknown option");
    }
    clock_gettime(CLOCK_MONOTONIC, &started);
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGUSR1, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);
    uart = open_uart(path);
    dome_init();
    while (!stop) {
        if (power_cycle) {
            power_cycle = 0;
            hal_reboot();
        }
        dome_poll();
        hal_idle();
    }
    uint8_t off[(DOME_LIGHT_CHANNELS + 7) / 8] = {0};
    hal_lights_write(off);
    return 0;
}
