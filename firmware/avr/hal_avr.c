/* The ATmega2560 build (Arduino Mega 2560 class board, 16 MHz): pin map and wiring in docs/firmware.md.
 *   UART0 (D0/D1, the board's USB serial): 115200 baud 8N1 (U2X, UBRR 16: 117647 baud, -2.1% ... within 8N1 margin)
 *   LED drivers: a chain of DOME_LIGHT_CHANNELS / 8 TPIC6B595 on SPI: MOSI PB2 (D51) -> SER IN,
 *     SCK PB1 (D52) -> SRCK, PB0 (D53) -> RCK (latch), PB5 (D11) -> /G (outputs enabled when low;
 *     a 10k pull-up keeps every light off while the MCU is in reset)
 *   shutter lines 0..7: PORTA (D22..D29), 8..15: PORTC (D37..D30), each through an opto-coupler
 *   clock: Timer0 in CTC mode, 1 kHz interrupt; micros from TCNT0 (4 us steps)
 *   hardware watchdog: 250 ms, fed by the main loop, so a hung firmware resets (lights off) */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <string.h>

#include "../src/dome.h"
#include "../src/hal.h"

#define RX_SIZE 128 /* a power of two; the host sends one command (< 64 bytes) at a time */
#define CONFIG_MAGIC 0xB7F2u
#define LIGHT_BYTES ((DOME_LIGHT_CHANNELS + 7) / 8)

struct stored_config {
    uint16_t magic;
    struct dome_config config;
};

/* The dome's configuration in EEPROM, written once per dome (avrdude -U eeprom:w:...; the simavr harness
 * writes it from its options). Without a valid record the defaults below describe a Dome I. */
static struct stored_config EEMEM stored = {CONFIG_MAGIC, {"btfdome-avr", "", 151, 151, 30000}};
static struct dome_config config;
static const struct dome_config defaults = {"btfdome-avr", "", 151, 151, 30000};

static volatile uint8_t rx_buf[RX_SIZE];
static volatile uint8_t rx_head, rx_tail;
static volatile uint32_t ms;

/* The watchdog stays on after a watchdog reset: switch it off before anything else. */
void early_wdt_off(void) __attribute__((naked, used, section(".init3")));
void early_wdt_off(void)
{
    MCUSR = 0;
    wdt_disable();
}

ISR(USART0_RX_vect)
{
    uint8_t c = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1) & (RX_SIZE - 1));
    if (next != rx_tail) {
        rx_buf[rx_head] = c;
        rx_head = next;
    }
}

ISR(TIMER0_COMPA_vect) { ms++; }

uint32_t hal_millis(void)
{
    uint8_t sreg = SREG;
    cli();
    uint32_t m = ms;
    SREG = sreg;
    return m;
}

uint32_t hal_micros(void)
{
    uint8_t sreg = SREG;
    cli();
    uint32_t m = ms;
    uint8_t t = TCNT0;
    if ((TIFR0 & _BV(OCF0A)) && t < 249)
        m++; /* the tick is pending: TCNT0 has already wrapped */
    SREG = sreg;
    return m * 1000u + (uint32_t)t * 4u;
}

int hal_uart_getc(void)
{
    if (rx_head == rx_tail)
        return -1;
    uint8_t c = rx_buf[rx_tail];
    rx_tail = (uint8_t)((rx_tail + 1) & (RX_SIZE - 1));
    return c;
}

void hal_uart_write(const char *data, uint16_t n)
{
    for (uint16_t i = 0; i < n; i++) {
        while (!(UCSR0A & _BV(UDRE0)))
            ;
        UCSR0A = (uint8_t)(UCSR0A | _BV(TXC0)); /* cleared by writing one: hal_reboot waits for it */
        UDR0 = (uint8_t)data[i];
    }
}

void hal_lights_write(const uint8_t *bits)
{
    /* the last register of the chain first: after LIGHT_BYTES bytes, register k holds bits[k] */
    for (int16_t k = LIGHT_BYTES - 1; k >= 0; k--) {
        SPDR = bits[k];
        while (!(SPSR & _BV(SPIF)))
            ;
    }
    PORTB = (uint8_t)(PORTB | _BV(PB0)); /* RCK rising edge: the outputs take the shifted bits */
    PORTB = (uint8_t)(PORTB & ~_BV(PB0));
}

void hal_shutters_write(const uint8_t *bits)
{
    PORTA = bits[0];
    PORTC = bits[1];
}

void hal_idle(void)
{
    wdt_reset();
    cli();
    if (rx_head == rx_tail) {
        sleep_enable();
        sei(); /* the instruction after sei runs before any interrupt: no wake-up is lost */
        sleep_cpu();
        sleep_disable();
    }
    sei();
}

void hal_reboot(void)
{
    while (!(UCSR0A & _BV(TXC0)))
        ; /* the reply's last byte is on the wire */
    PORTB = (uint8_t)(PORTB | _BV(PB5));
    wdt_enable(WDTO_15MS);
    for (;;)
        ;
}

const struct dome_config *hal_config(void) { return &config; }

static void load_config(void)
{
    struct stored_config s;
    eeprom_read_block(&s, &stored, sizeof s);
    s.config.dome_id[DOME_NAME_MAX] = '\0';
    s.config.layout[DOME_NAME_MAX] = '\0';
    if (s.magic == CONFIG_MAGIC && s.config.n_lights >= 1 && s.config.n_lights <= DOME_LIGHT_CHANNELS &&
        s.config.n_cameras >= 1 && s.config.dome_id[0] && s.config.watchdog_ms >= 1)
        config = s.config;
    else
        config = defaults;
}

int main(void)
{
    PORTB = _BV(PB5); /* /G high: outputs off until the chain holds zeros */
    DDRB = _BV(PB0) | _BV(PB1) | _BV(PB2) | _BV(PB5);
    PORTA = 0;
    PORTC = 0;
    DDRA = 0xFF;
    DDRC = 0xFF;
    SPCR = _BV(SPE) | _BV(MSTR); /* mode 0, MSB first */
    SPSR = _BV(SPI2X);           /* 8 MHz: TPIC6B595 take 10 MHz */
    UBRR0 = 16;
    UCSR0A = _BV(U2X0);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    TCCR0A = _BV(WGM01);
    OCR0A = 249;
    TCCR0B = _BV(CS01) | _BV(CS00); /* 16 MHz / 64 / 250 = 1 kHz */
    TIMSK0 = _BV(OCIE0A);
    SMCR = 0; /* sleep mode idle: the UART and Timer0 wake the core */
    load_config();
    sei();
    dome_init(); /* shifts zeros into the chain */
    PORTB = (uint8_t)(PORTB & ~_BV(PB5));
    wdt_enable(WDTO_250MS);
    for (;;) {
        wdt_reset();
        dome_poll();
        hal_idle();
    }
}
