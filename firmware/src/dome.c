/* The portable dome controller: line input, command parser, reply cache scoped to a host
 * session, light on-time watchdog, "! BOOT" after reset, EXPOSE with the shutter lines held
 * for the commanded exposure. No dynamic memory; every buffer is sized here. */
#include "dome.h"

#include <string.h>

#include "hal.h"
#include "proto.h"

#define LIGHT_BYTES ((DOME_LIGHT_CHANNELS + 7) / 8)
#define SHUTTER_BYTES ((DOME_SHUTTER_LINES + 7) / 8)
/* Every valid command body fits ("65535 EXPOSE 159 10000000 ALL", a HELLO with its session); a longer one
 * is refused (ERR, no effect) and not cached. */
#define CACHED_COMMAND_MAX 40
/* Cached reply bodies: long enough for HELLO; a longer STATUS is executed again when repeated (it has no effect). */
#define CACHED_REPLY_MAX 128
#define SESSION_MAX 16

struct cache_entry {
    uint8_t used;
    uint8_t command_len;
    uint8_t reply_len;
    char command[CACHED_COMMAND_MAX];
    char reply[CACHED_REPLY_MAX];
};

static struct {
    const struct dome_config *config;
    char line[PROTO_MAX_FRAME + 1];
    uint16_t line_len;
    uint8_t skipping;                 /* an overlong line: drop bytes up to the next '\n' */
    uint8_t lights_on[LIGHT_BYTES];   /* switched on by LIGHT */
    uint32_t on_since_ms[DOME_LIGHT_CHANNELS];
    uint8_t outputs[LIGHT_BYTES];     /* what the LED drivers show (lights_on, plus EXPOSE's light) */
    uint8_t shutters[SHUTTER_BYTES];
    struct cache_entry cache[DOME_CACHE_SIZE];
    uint8_t cache_next;
    char session[SESSION_MAX + 1];
    uint32_t shots;
    uint32_t booted_ms;
    uint8_t boot_sent;
    uint8_t reset_due;
    uint32_t watchdog_checked_ms;
    struct proto_frame out;
} d;

static uint8_t bit_get(const uint8_t *bits, uint16_t i) { return (uint8_t)((bits[i >> 3] >> (i & 7)) & 1); }
static void bit_set(uint8_t *bits, uint16_t i, uint8_t on)
{
    if (on)
        bits[i >> 3] = (uint8_t)(bits[i >> 3] | (1u << (i & 7)));
    else
        bits[i >> 3] = (uint8_t)(bits[i >> 3] & ~(1u << (i & 7)));
}

static void show_lights(void)
{
    memcpy(d.outputs, d.lights_on, LIGHT_BYTES);
    hal_lights_write(d.outputs);
}

uint16_t dome_shutter_line(uint16_t camera, uint16_t n_cameras)
{
    if (n_cameras <= DOME_SHUTTER_LINES)
        return camera;
    return (uint16_t)((uint32_t)camera * DOME_SHUTTER_LINES / n_cameras);
}

void dome_init(void)
{
    memset(&d, 0, sizeof d);
    d.config = hal_config();
    hal_shutters_write(d.shutters);
    show_lights();
    d.booted_ms = hal_millis();
}

/* -- replies ---------------------------------------------------------------------------------- */

static void send_frame(void)
{
    uint16_t n = proto_finish(&d.out);
    if (n)
        hal_uart_write(d.out.text, n);
}

static void begin_ok(const char *seq)
{
    proto_begin(&d.out);
    proto_add(&d.out, seq);
    proto_add(&d.out, " OK");
}

static void err(const char *seq, const char *code, const char *text1, const char *text2, const char *text3)
{
    proto_begin(&d.out);
    proto_add(&d.out, seq);
    proto_add(&d.out, " ERR ");
    proto_add(&d.out, code);
    proto_add(&d.out, " ");
    proto_add(&d.out, text1);
    proto_add(&d.out, text2);
    proto_add(&d.out, text3);
}

static void event_fault(uint16_t light)
{
    proto_begin(&d.out);
    proto_add(&d.out, "! FAULT code=WATCHDOG");
    proto_field_uint(&d.out, "light", light);
    send_frame();
}

/* -- arguments -------------------------------------------------------------------------------- */

/* 1 if token is a whole number in low..high (into *value); else the reply is an ERR, 0 */
static uint8_t integer_arg(const char *seq, const char *token, const char *what, uint32_t low, uint32_t high,
                           uint32_t *value)
{
    uint8_t r = proto_uint(token, high, value);
    if (r == 0) {
        err(seq, "BADARG", what, " ", token);
        proto_add(&d.out, " is not a whole number");
        return 0;
    }
    if (r == 2 || *value < low) {
        err(seq, "RANGE", what, " ", token);
        proto_add(&d.out, " is outside ");
        proto_add_uint(&d.out, low);
        proto_add(&d.out, "..");
        proto_add_uint(&d.out, high);
        return 0;
    }
    return 1;
}

static uint8_t arity(const char *seq, const char *verb, uint8_t n_args, uint8_t wanted)
{
    if (n_args == wanted)
        return 1;
    err(seq, "BADARG", verb, " takes ", "");
    proto_add_uint(&d.out, wanted);
    proto_add(&d.out, " arguments, got ");
    proto_add_uint(&d.out, n_args);
    return 0;
}

static uint8_t session_token(const char *token)
{
    size_t n = strlen(token);
    if (n < 1 || n > SESSION_MAX)
        return 0;
    for (size_t i = 0; i < n; i++) {
        char c = token[i];
        if (!((c >= '0' && c <= '9') || (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z')))
            return 0;
    }
    return 1;
}

/* -- commands: each leaves its reply in d.out ------------------------------------------------- */

static void do_hello(char **t, uint8_t n)
{
    if (!arity(t[0], t[1], (uint8_t)(n - 2), 1))
        return;
    if (!session_token(t[2])) {
        err(t[0], "BADARG", "session ", t[2], " is not 1 to 16 letters and digits");
        return;
    }
    strcpy(d.session, t[2]);
    begin_ok(t[0]);
    proto_field(&d.out, "dome", d.config->dome_id);
    proto_field(&d.out, "fw", DOME_FW_VERSION);
    proto_field_uint(&d.out, "proto", PROTO_VERSION);
    proto_field_uint(&d.out, "lights", d.config->n_lights);
    proto_field_uint(&d.out, "cams", d.config->n_cameras);
    proto_field(&d.out, "session", d.session);
    if (d.config->layout[0])
        proto_field(&d.out, "layout", d.config->layout);
}

static void do_light(char **t, uint8_t n)
{
    uint32_t light;
    if (!arity(t[0], t[1], (uint8_t)(n - 2), 2) ||
        !integer_arg(t[0], t[2], "light", 0, d.config->n_lights - 1u, &light))
        return;
    uint8_t on = strcmp(t[3], "ON") == 0;
    if (!on && strcmp(t[3], "OFF") != 0) {
        err(t[0], "BADARG", "state ", t[3], " is neither ON nor OFF");
        return;
    }
    if (on && !bit_get(d.lights_on, (uint16_t)light))
        d.on_since_ms[light] = hal_millis();
    bit_set(d.lights_on, (uint16_t)light, on);
    show_lights();
    begin_ok(t[0]);
    proto_field_uint(&d.out, "light", light);
    proto_field(&d.out, "state", on ? "ON" : "OFF");
}

static void do_alloff(char **t, uint8_t n)
{
    if (!arity(t[0], t[1], (uint8_t)(n - 2), 0))
        return;
    memset(d.lights_on, 0, LIGHT_BYTES);
    show_lights();
    begin_ok(t[0]);
}

/* Hold the shutter lines of `cameras` for exposure_us with `light` on; the LED drivers show the light
 * before the shutters close and until they open again. */
static void expose(uint16_t light, uint32_t exposure_us, int32_t camera)
{
    bit_set(d.outputs, light, 1);
    hal_lights_write(d.outputs);
    memset(d.shutters, 0, SHUTTER_BYTES);
    if (camera < 0) {
        for (uint16_t c = 0; c < d.config->n_cameras; c++)
            bit_set(d.shutters, dome_shutter_line(c, d.config->n_cameras), 1);
    } else {
        bit_set(d.shutters, dome_shutter_line((uint16_t)camera, d.config->n_cameras), 1);
    }
    uint32_t start = hal_micros();
    hal_shutters_write(d.shutters);
    for (uint32_t held = 0; held < exposure_us; held = hal_micros() - start) {
        if (exposure_us - held > 2000)
            hal_idle(); /* wakes within a millisecond; the UART keeps receiving meanwhile */
    }
    memset(d.shutters, 0, SHUTTER_BYTES);
    hal_shutters_write(d.shutters);
    show_lights();
    d.shots++;
}

static void do_expose(char **t, uint8_t n)
{
    uint32_t light, us, camera = 0;
    if (!arity(t[0], t[1], (uint8_t)(n - 2), 3) ||
        !integer_arg(t[0], t[2], "light", 0, d.config->n_lights - 1u, &light) ||
        !integer_arg(t[0], t[3], "exposure", 1, DOME_MAX_EXPOSURE_US, &us))
        return;
    uint8_t all = strcmp(t[4], "ALL") == 0;
    if (!all && !integer_arg(t[0], t[4], "camera", 0, d.config->n_cameras - 1u, &camera))
        return;
    expose((uint16_t)light, us, all ? -1 : (int32_t)camera);
    begin_ok(t[0]);
    proto_field_uint(&d.out, "light", light);
    proto_field_uint(&d.out, "us", us);
    proto_field_uint(&d.out, "cams", all ? d.config->n_cameras : 1u);
    proto_field_uint(&d.out, "shot", d.shots);
}

static void do_status(char **t, uint8_t n)
{
    if (!arity(t[0], t[1], (uint8_t)(n - 2), 0))
        return;
    begin_ok(t[0]);
    proto_add(&d.out, " lights_on=");
    uint8_t any = 0;
    for (uint16_t i = 0; i < d.config->n_lights; i++) {
        if (bit_get(d.lights_on, i)) {
            if (any)
                proto_add(&d.out, ",");
            proto_add_uint(&d.out, i);
            any = 1;
        }
    }
    if (!any)
        proto_add(&d.out, "none");
    proto_field_uint(&d.out, "shots", d.shots);
    proto_field_uint(&d.out, "uptime_ms", hal_millis() - d.booted_ms);
    if (d.out.overflow)
        err(t[0], "RANGE", "too many lights on to list", "", "");
}

static void do_reset(char **t, uint8_t n)
{
    if (!arity(t[0], t[1], (uint8_t)(n - 2), 0))
        return;
    begin_ok(t[0]);
    proto_field_uint(&d.out, "rebooting", 1);
    d.reset_due = 1;
}

static void do_ping(char **t, uint8_t n)
{
    if (arity(t[0], t[1], (uint8_t)(n - 2), 0))
        begin_ok(t[0]);
}

struct verb {
    const char *name;
    void (*run)(char **tokens, uint8_t n);
};

static const struct verb verbs[] = {
    {"HELLO", do_hello}, {"PING", do_ping},     {"LIGHT", do_light}, {"ALLOFF", do_alloff},
    {"EXPOSE", do_expose}, {"STATUS", do_status}, {"RESET", do_reset},
};

/* -- the reply cache ---------------------------------------------------------------------------- */

static struct cache_entry *cached(const char *body, uint16_t len)
{
    for (uint8_t i = 0; i < DOME_CACHE_SIZE; i++) {
        struct cache_entry *e = &d.cache[i];
        if (e->used && e->command_len == len && memcmp(e->command, body, len) == 0)
            return e;
    }
    return 0;
}

/* a command with a cached seq but other content replaces that entry: one entry per seq */
static void remember(const char *body, uint16_t len, uint16_t seq_len)
{
    if (len > CACHED_COMMAND_MAX || d.out.len > CACHED_REPLY_MAX)
        return;
    struct cache_entry *slot = 0;
    for (uint8_t i = 0; i < DOME_CACHE_SIZE && !slot; i++) {
        struct cache_entry *e = &d.cache[i];
        if (e->used && e->command_len > seq_len && memcmp(e->command, body, seq_len + 1u) == 0)
            slot = e;
    }
    if (!slot) {
        slot = &d.cache[d.cache_next];
        d.cache_next = (uint8_t)((d.cache_next + 1) % DOME_CACHE_SIZE);
    }
    slot->used = 1;
    slot->command_len = (uint8_t)len;
    memcpy(slot->command, body, len);
    slot->reply_len = (uint8_t)d.out.len;
    memcpy(slot->reply, d.out.text, d.out.len);
}

/* -- one line ----------------------------------------------------------------------------------- */

static void handle_line(void)
{
    int16_t len = proto_check_frame(d.line, d.line_len);
    if (len < 0)
        return; /* garbled: no reply, the host retries with the same seq */
    char body[PROTO_MAX_FRAME];
    memcpy(body, d.line, (size_t)len + 1u);
    char *t[PROTO_MAX_TOKENS];
    int8_t n = proto_tokens(d.line, t, PROTO_MAX_TOKENS);
    uint32_t seq;
    if (n < 2 || strlen(t[0]) > 5 || proto_uint(t[0], 65535, &seq) != 1)
        return;
    const struct verb *verb = 0;
    for (uint8_t i = 0; i < sizeof verbs / sizeof verbs[0]; i++)
        if (strcmp(t[1], verbs[i].name) == 0)
            verb = &verbs[i];
    if (!verb)
        return;
    if (verb->run == do_hello && n == 3 && session_token(t[2]) && strcmp(t[2], d.session) != 0)
        memset(d.cache, 0, sizeof d.cache); /* a new host session: its seq numbers say nothing of the last one's */
    struct cache_entry *hit = cached(body, (uint16_t)len);
    if (hit) {
        memcpy(d.out.text, hit->reply, hit->reply_len);
        d.out.len = hit->reply_len;
        d.out.overflow = 0;
    } else {
        verb->run(t, (uint8_t)n);
        remember(body, (uint16_t)len, (uint16_t)strlen(t[0]));
    }
    send_frame();
}

static void watchdog(void)
{
    uint32_t now = hal_millis();
    if (now == d.watchdog_checked_ms)
        return; /* once a millisecond is enough, and cheap on 8 MHz-class cores */
    d.watchdog_checked_ms = now;
    for (uint16_t i = 0; i < d.config->n_lights; i++) {
        if (bit_get(d.lights_on, i) && (uint32_t)(now - d.on_since_ms[i]) > d.config->watchdog_ms) {
            bit_set(d.lights_on, i, 0);
            show_lights();
            event_fault(i);
        }
    }
}

void dome_poll(void)
{
    if (!d.boot_sent) {
        if ((uint32_t)(hal_millis() - d.booted_ms) < DOME_BOOT_DELAY_MS)
            return; /* booting: input is lost, as the Python firmware's */
        while (hal_uart_getc() >= 0)
            ;
        proto_begin(&d.out);
        proto_add(&d.out, "! BOOT");
        proto_field(&d.out, "dome", d.config->dome_id);
        proto_field(&d.out, "fw", DOME_FW_VERSION);
        send_frame();
        d.boot_sent = 1;
    }
    int c;
    while ((c = hal_uart_getc()) >= 0) {
        if (c == '\n') {
            if (!d.skipping)
                handle_line();
            d.skipping = 0;
            d.line_len = 0;
            if (d.reset_due) {
                hal_reboot();
                return;
            }
        } else if (!d.skipping) {
            if (d.line_len >= PROTO_MAX_FRAME) {
                d.skipping = 1;
            } else {
                d.line[d.line_len++] = (char)c;
            }
        }
    }
    watchdog();
}
