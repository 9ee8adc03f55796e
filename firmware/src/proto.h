/* Framing of docs/protocol.md: CRC-16/CCITT-FALSE, frame check, tokens, frame building. */
#ifndef DOME_PROTO_H
#define DOME_PROTO_H

#include <stdint.h>

#define PROTO_VERSION 2
#define PROTO_MAX_FRAME 256 /* bytes, terminator included */
#define PROTO_MAX_TOKENS 8

uint16_t proto_crc16(const char *data, uint16_t n);

/* Check one received line (without '\n'; a final '\r' is dropped): printable ASCII,
 * "<body>*<4 upper-case hex>" with a matching CRC. Returns the body length, or -1. */
int16_t proto_check_frame(char *line, uint16_t n);

/* Split a checked body in place at single spaces; -1 for empty tokens or too many. */
int8_t proto_tokens(char *body, char **tokens, uint8_t max_tokens);

/* A frame under construction: body text, then proto_finish appends "*CRC\n". */
struct proto_frame {
    char text[PROTO_MAX_FRAME + 1];
    uint16_t len;
    uint8_t overflow;
};
void proto_begin(struct proto_frame *f);
void proto_add(struct proto_frame *f, const char *text);
void proto_add_uint(struct proto_frame *f, uint32_t value);
/* " key=" then the value */
void proto_field(struct proto_frame *f, const char *key, const char *value);
void proto_field_uint(struct proto_frame *f, const char *key, uint32_t value);
/* Append "*XXXX\n"; returns the frame length or 0 if it would be longer than PROTO_MAX_FRAME. */
uint16_t proto_finish(struct proto_frame *f);

/* A decimal token 0..max without sign; 0: not digits, 1: in range, 2: too large. */
uint8_t proto_uint(const char *token, uint32_t max, uint32_t *value);

#endif
