#define _XOPEN_SOURCE 700
#define _DEFAULT_SOURCE
#include "process.h"

#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <unistd.h>

volatile sig_atomic_t posix_power_cycle, posix_stop;

static const char *program_name = "dome", *usage_text = "";

void posix_set_usage(const char *program, const char *usage_line)
{
    program_name = program;
    usage_text = usage_line;
}

void posix_usage(const char *why)
{
    fprintf(stderr, "%s: %s\nusage: %s %s\n", program_name, why, program_name, usage_text);
    exit(2);
}

unsigned long posix_number(const char *text, unsigned long low, unsigned long high, const char *what)
{
    char *end;
    errno = 0;
    unsigned long v = strtoul(text, &end, 10);
    if (errno || *end || end == text || v < low || v > high) {
        char why[128];
        snprintf(why, sizeof why, "%s must be a whole number %lu..%lu, got %s", what, low, high, text);
        posix_usage(why);
    }
    return v;
}

void posix_name(char *dst, size_t max, const char *text, const char *what)
{
    size_t n = strlen(text);
    if (n > max || strpbrk(text, " *=") != NULL) {
        char why[128];
        snprintf(why, sizeof why, "%s must be at most %zu characters without spaces, '*' or '='", what, max);
        posix_usage(why);
    }
    memcpy(dst, text, n + 1);
}

int posix_open_uart(const char *path)
{
    int fd = path ? open(path, O_RDWR | O_NOCTTY | O_NONBLOCK) : posix_openpt(O_RDWR | O_NOCTTY | O_NONBLOCK);
    if (fd < 0 || (!path && (grantpt(fd) || unlockpt(fd)))) {
        fprintf(stderr, "%s: cannot open %s: %s\n", program_name, path ? path : "a pseudo-terminal", strerror(errno));
        exit(2);
    }
    if (!path) {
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

static void on_signal(int sig)
{
    if (sig == SIGUSR1)
        posix_power_cycle = 1;
    else
        posix_stop = 1;
}

void posix_signals(void)
{
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGUSR1, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);
}
