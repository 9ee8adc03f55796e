#include "proto.h"

#include <string.h>

uint16_t proto_crc16(const char *data, uint16_t n)
{
    /* bit by bit: 8 shifts a byte cost less flash and RAM than a 512-byte table, and the line is slow */
    uint16_t crc = 0xFFFF;
    for (uint16_t i = 0; i < n; i++) {
        crc ^= (uint16_t)((uint8_t)data[i]) << 8;
        for (uint8_t b = 0; b < 8; b++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

static int8_t hex_digit(char c)
{
    if (c >= '0' && c <= '9')
        return (int8_t)(c - '0');
    if (c >= 'A' && c <= 'F')
        return (int8_t)(c - 'A' + 10);
    return -1;
}

int16_t proto_check_frame(char *line, uint16_t n)
{
    if (n > 0 && line[n - 1] == '\r')
        n--;
    if (n < 5 || n + 1 > PROTO_MAX_FRAME)
        return -1;
    for (uint16_t i = 0; i < n; i++)
        if (line[i] < 0x20 || line[i] > 0x7E)
            return -1;
    uint16_t star = n - 5;
    if (line[star] != '*')
        return -1;
    for (uint16_t i = 0; i < star; i++)
        if (line[i] == '*')
            return -1;
    uint16_t crc = 0;
    for (uint8_t i = 0; i < 4; i++) {
        int8_t d = hex_digit(line[star + 1 + i]);
        if (d < 0)
            return -1;
        crc = (uint16_t)((crc << 4) | (uint8_t)d);
    }
    if (crc != proto_crc16(line, star))
        return -1;
    line[star] = '\0';
    return (int16_t)star;
}

int8_t proto_tokens(char *body, char **tokens, uint8_t max_tokens)
{
    uint8_t count = 0;
    char *start = body;
    for (char *p = body;; p++) {
        if (*p == ' ' || *p == '\0') {
            if (p == start || count == max_tokens)
                return -1;
            tokens[count++] = start;
            if (*p == '\0')
                return (int8_t)count;
            *p = '\0';
            start = p + 1;
        }
    }
}

void proto_begin(struct proto_frame *f)
{
    f->len = 0;
    f->overflow = 0;
    f->text[0] = '\0';
}

void proto_add(struct proto_frame *f, const char *text)
{
    size_t n = strlen(text);
    if (f->len + n + 6 > PROTO_MAX_FRAME) { /* room for "*XXXX\n" */
        f->overflow = 1;
        return;
    }
    memcpy(f->text + f->len, text, n);
    f->len = (uint16_t)(f->len + n);
    f->text[f->len] = '\0';
}

void proto_add_uint(struct proto_frame *f, uint32_t value)
{
    char digits[11];
    uint8_t i = sizeof digits - 1;
    digits[i] = '\0';
    do {
        digits[--i] = (char)('0' + value % 10);
        value /= 10;
    } while (value);
    proto_add(f, digits + i);
}

void proto_field(struct proto_frame *f, const char *key, const char *value)
{
    proto_add(f, " ");
    proto_add(f, key);
    proto_add(f, "=");
    proto_add(f, value);
}

void proto_field_uint(struct proto_frame *f, const char *key, uint32_t value)
{
    proto_add(f, " ");
    proto_add(f, key);
    proto_add(f, "=");
    proto_add_uint(f, value);
}

uint16_t proto_finish(struct proto_frame *f)
{
    static const char hex[] = "0123456789ABCDEF";
    if (f->overflow)
        return 0;
    uint16_t crc = proto_crc16(f->text, f->len);
    char *p = f->text + f->len;
    *p++ = '*';
    for (int shift = 12; shift >= 0; shift -= 4)
        *p++ = hex[(crc >> shift) & 0xF];
    *p++ = '\n';
    *p = '\0';
    f->len = (uint16_t)(f->len + 6);
    return f->len;
}

uint8_t proto_uint(const char *token, uint32_t max, uint32_t *value)
{
    uint32_t v = 0;
    uint8_t big = 0;
    if (*token == '\0')
        return 0;
    for (; *token; token++) {
        if (*token < '0' || *token > '9')
            return 0;
        if (!big) {
            v = v * 10 + (uint32_t)(*token - '0');
            if (v > max)
                big = 1;
        }
    }
    *value = v;
    return big ? 2 : 1;
}
