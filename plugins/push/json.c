// A minimal reader for flat JSON objects (see json.h).
#include "json.h"

#include <stdlib.h>
#include <string.h>

typedef struct {
    const char *p;
    const char *end;
} cursor;

static void skip_ws(cursor *c) {
    while (c->p < c->end && (*c->p == ' ' || *c->p == '\n' || *c->p == '\r' || *c->p == '\t')) c->p++;
}

// Read a string at the cursor into out (NULL: just skip it). Returns false on malformed input.
static bool read_string(cursor *c, char *out, size_t cap) {
    if (c->p >= c->end || *c->p != '"') return false;
    c->p++;
    size_t n = 0;
    while (c->p < c->end && *c->p != '"') {
        char ch = *c->p++;
        if (ch == '\\') {
            if (c->p >= c->end) return false;
            ch = *c->p++;
            if (ch != '"' && ch != '\\' && ch != '/') {
                if (out) return false;  // only needed for skipping; keep going then
            }
        }
        if (out) {
            if (n + 1 >= cap) return false;
            out[n++] = ch;
        }
    }
    if (c->p >= c->end) return false;
    c->p++;
    if (out) out[n] = '\0';
    return true;
}

static bool read_number(cursor *c, double *out) {
    char buf[64];
    size_t n = 0;
    while (c->p < c->end && n + 1 < sizeof buf && strchr("+-0123456789.eE", *c->p)) buf[n++] = *c->p++;
    if (n == 0) return false;
    buf[n] = '\0';
    char *stop = NULL;
    double v = strtod(buf, &stop);
    if (stop != buf + n) return false;
    if (out) *out = v;
    return true;
}

static bool skip_value(cursor *c) {
    skip_ws(c);
    if (c->p >= c->end) return false;
    char ch = *c->p;
    if (ch == '"') return read_string(c, NULL, 0);
    if (ch == '{' || ch == '[') {
        char close = ch == '{' ? '}' : ']';
        c->p++;
        skip_ws(c);
        if (c->p < c->end && *c->p == close) {
            c->p++;
            return true;
        }
        for (;;) {
            if (ch == '{') {
                skip_ws(c);
                if (!read_string(c, NULL, 0)) return false;
                skip_ws(c);
                if (c->p >= c->end || *c->p++ != ':') return false;
            }
            if (!skip_value(c)) return false;
            skip_ws(c);
            if (c->p >= c->end) return false;
            if (*c->p == ',') {
                c->p++;
                continue;
            }
            if (*c->p++ == close) return true;
            return false;
        }
    }
    if (strchr("-0123456789", ch)) return read_number(c, NULL);
    static const char *literals[] = {"true", "false", "null"};
    for (size_t i = 0; i < 3; i++) {
        size_t l = strlen(literals[i]);
        if ((size_t)(c->end - c->p) >= l && memcmp(c->p, literals[i], l) == 0) {
            c->p += l;
            return true;
        }
    }
    return false;
}

// Position the cursor on the value of top-level member `key`.
static bool find(const char *json, size_t len, const char *key, cursor *c) {
    c->p = json;
    c->end = json + len;
    skip_ws(c);
    if (c->p >= c->end || *c->p++ != '{') return false;
    char name[64];
    for (;;) {
        skip_ws(c);
        if (!read_string(c, name, sizeof name)) return false;
        skip_ws(c);
        if (c->p >= c->end || *c->p++ != ':') return false;
        skip_ws(c);
        if (strcmp(name, key) == 0) return true;
        if (!skip_value(c)) return false;
        skip_ws(c);
        if (c->p >= c->end || *c->p++ != ',') return false;
    }
}

bool json_string(const char *json, size_t len, const char *key, char *out, size_t cap) {
    cursor c;
    return find(json, len, key, &c) && read_string(&c, out, cap);
}

bool json_number(const char *json, size_t len, const char *key, double *out) {
    cursor c;
    return find(json, len, key, &c) && read_number(&c, out);
}

bool json_numbers(const char *json, size_t len, const char *key, double *out, size_t n) {
    cursor c;
    if (!find(json, len, key, &c) || c.p >= c.end || *c.p++ != '[') return false;
    for (size_t i = 0; i < n; i++) {
        skip_ws(&c);
        if (!read_number(&c, &out[i])) return false;
        skip_ws(&c);
        if (c.p >= c.end) return false;
        char sep = *c.p++;
        if (sep != (i + 1 == n ? ']' : ',')) return false;
    }
    return true;
}
