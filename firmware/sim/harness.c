/* dome-simavr: the ATmega2560 build (build/dome-avr.elf) in simavr, as on the board.
 *   UART0 <-> a terminal: --uart TTY (a pseudo-terminal's slave), or a new pseudo-terminal printed as "P <path>"
 *   EEPROM: the dome's configuration from the options, as a lab writes it once per dome
 *   records, on stdout, with the simulated time in microseconds:
 *     "L <us> <hex>" the LED driver outputs of the TPIC6B595 chain (SPI bytes shifted, RCK latches, /G enables)
 *     "S <us> <hex>" the 16 shutter lines (PORTA, PORTC)
 *   The simulation is held to wall-clock time (it runs faster than the board when the core sleeps).
 *   SIGUSR1: power cycle (avr_reset); SIGTERM/SIGINT: stop. On exit the peak stack use goes to stderr. */
#define _XOPEN_SOURCE 700
#define _DEFAULT_SOURCE
#include <errno.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "../posix/process.h"
#include "avr_eeprom.h"
#include "avr_ioport.h"
#include "avr_spi.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_time.h"

#define CHAIN_BYTES 20 /* 160 LED channels: DOME_LIGHT_CHANNELS of the AVR build */
#define NAME_MAX_ 16
#define CONFIG_MAGIC 0xB7F2u

/* the EEPROM record of avr/hal_avr.c (avr-gcc: packed, little-endian) */
struct __attribute__((packed)) stored_config {
    uint16_t magic;
    char dome_id[NAME_MAX_ + 1];
    char layout[NAME_MAX_ + 1];
    uint16_t n_lights, n_cameras;
    uint32_t watchdog_ms;
};

static avr_t *avr;
static int uart = -1;
static int xon = 1;
static uint8_t chain[CHAIN_BYTES], latched[CHAIN_BYTES];
static uint8_t portb, ddrb, porta, ddra, portc, ddrc;
static uint8_t shown_lights[CHAIN_BYTES], shown_shutters[2];

static unsigned long long now_us(void) { return (unsigned long long)avr_cycles_to_usec(avr, avr->cycle); }

static void emit(char kind, const uint8_t *bits, int n)
{
    char line[16 + 24 + 2 * CHAIN_BYTES];
    int pos = snprintf(line, sizeof line, "%c %llu ", kind, now_us());
    for (int i = 0; i < n; i++)
        pos += snprintf(line + pos, sizeof line - (size_t)pos, "%02x", bits[i]);
    line[pos++] = '\n';
    if (write(STDOUT_FILENO, line, (size_t)pos) < 0)
        posix_stop = 1;
}

/* what the LED drivers and opto-couplers show, from the pins as the MCU drives them */
static void update_outputs(void)
{
    uint8_t lights[CHAIN_BYTES] = {0};
    int enabled = (ddrb & (1 << 5)) && !(portb & (1 << 5)); /* /G driven low; an input is pulled up */
    if (enabled)
        memcpy(lights, latched, CHAIN_BYTES);
    if (memcmp(lights, shown_lights, CHAIN_BYTES)) {
        memcpy(shown_lights, lights, CHAIN_BYTES);
        emit('L', lights, CHAIN_BYTES);
    }
    uint8_t shutters[2] = {(uint8_t)(porta & ddra), (uint8_t)(portc & ddrc)};
    if (memcmp(shutters, shown_shutters, 2)) {
        memcpy(shown_shutters, shutters, 2);
        emit('S', shutters, 2);
    }
}

static void on_spi(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    memmove(chain + 1, chain, CHAIN_BYTES - 1); /* SER OUT of register k feeds register k + 1 */
    chain[0] = (uint8_t)value;
}

static void on_port(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    char port = (char)(long)param;
    if (port == 'B') {
        if (!(portb & 1) && (value & 1))
            memcpy(latched, chain, CHAIN_BYTES); /* RCK rising edge */
        portb = (uint8_t)value;
    } else if (port == 'A') {
        porta = (uint8_t)value;
    } else {
        portc = (uint8_t)value;
    }
    update_outputs();
}

static void on_direction(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    char port = (char)(long)param;
    *(port == 'B' ? &ddrb : port == 'A' ? &ddra : &ddrc) = (uint8_t)value;
    update_outputs();
}

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    uint8_t c = (uint8_t)value;
    while (write(uart, &c, 1) < 0 && (errno == EAGAIN || errno == EINTR)) {
        struct pollfd p = {uart, POLLOUT, 0};
        poll(&p, 1, 10);
    }
}

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param) { (void)irq, (void)value, (void)param, xon = 1; }
static void on_xoff(struct avr_irq_t *irq, uint32_t value, void *param) { (void)irq, (void)value, (void)param, xon = 0; }

static void wire(char port)
{
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port), IOPORT_IRQ_PIN_ALL), on_port,
                            (void *)(long)port);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port), IOPORT_IRQ_DIRECTION_ALL),
                            on_direction, (void *)(long)port);
}

static void write_config(const struct stored_config *c)
{
    avr_eeprom_desc_t ee = {.ee = (uint8_t *)c, .offset = 0, .size = sizeof *c};
    avr_ioctl(avr, AVR_IOCTL_EEPROM_SET, &ee);
}

static uint64_t wall_ns(const struct timespec *start)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint64_t)(t.tv_sec - start->tv_sec) * 1000000000u + (uint64_t)(t.tv_nsec - start->tv_nsec);
}

int main(int argc, char **argv)
{
    const char *path = NULL, *elf = NULL;
    struct stored_config config = {CONFIG_MAGIC, "btfdome-avr", "", 151, 151, 30000};
    posix_set_usage("dome-simavr",
                    "--elf FILE [--uart TTY] [--dome-id ID] [--layout NAME] [--lights N] [--cameras N] [--watchdog-ms MS]");
    for (int i = 1; i < argc; i += 2) {
        if (i + 1 >= argc)
            posix_usage("every option takes a value");
        const char *opt = argv[i], *val = argv[i + 1];
        if (!strcmp(opt, "--uart"))
            path = val;
        else if (!strcmp(opt, "--elf"))
            elf = val;
        else if (!strcmp(opt, "--dome-id"))
            posix_name(config.dome_id, NAME_MAX_, val, "--dome-id");
        else if (!strcmp(opt, "--layout"))
            posix_name(config.layout, NAME_MAX_, val, "--layout");
        else if (!strcmp(opt, "--lights"))
            config.n_lights = (uint16_t)posix_number(val, 1, 8 * CHAIN_BYTES, "--lights");
        else if (!strcmp(opt, "--cameras"))
            config.n_cameras = (uint16_t)posix_number(val, 1, 65535, "--cameras");
        else if (!strcmp(opt, "--watchdog-ms"))
            config.watchdog_ms = (uint32_t)posix_number(val, 1, 3600000, "--watchdog-ms");
        else
            posix_usage("unknown option");
    }
    if (!elf)
        posix_usage("--elf is required");
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(elf, &fw)) {
        fprintf(stderr, "dome-simavr: cannot read %s\n", elf);
        return 2;
    }
    avr = avr_make_mcu_by_name("atmega2560");
    if (!avr)
        return 1;
    avr_init(avr);
    avr->frequency = 16000000;
    avr->log = LOG_ERROR;
    avr_load_firmware(avr, &fw);
    write_config(&config);

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), on_uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), on_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), on_xoff, NULL);
    avr_irq_t *uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_SPI_GETIRQ(0), SPI_IRQ_OUTPUT), on_spi, NULL);
    wire('A');
    wire('B');
    wire('C');

    posix_signals();
    uart = posix_open_uart(path);

    struct timespec start;
    clock_gettime(CLOCK_MONOTONIC, &start);
    uint16_t stack_low = 0xFFFF;
    unsigned steps = 0;
    while (!posix_stop) {
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "dome-simavr: the firmware stopped (state %d)\n", state);
            return 1;
        }
        uint16_t sp = (uint16_t)(avr->data[0x5D] | (avr->data[0x5E] << 8));
        if (sp < stack_low && sp > 0x200)
            stack_low = sp;
        if (++steps % 256)
            continue;
        if (posix_power_cycle) {
            posix_power_cycle = 0;
            avr_reset(avr); /* the EEPROM keeps its contents, as on the board */
        }
        unsigned char c;
        while (xon && read(uart, &c, 1) == 1)
            avr_raise_irq(uart_in, c);
        /* keep simulated time at wall-clock time: sleep while the simulation is ahead */
        uint64_t sim_ns = avr_cycles_to_nsec(avr, avr->cycle);
        uint64_t wall = wall_ns(&start);
        if (sim_ns > wall + 1000000u)
            usleep((useconds_t)((sim_ns - wall) / 1000u));
    }
    fprintf(stderr, "dome-simavr: peak stack use %u bytes (SP low 0x%04X, RAMEND 0x21FF)\n", 0x21FFu - stack_low,
            stack_low);
    return 0;
}
