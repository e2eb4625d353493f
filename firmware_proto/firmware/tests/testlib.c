/* testlib.c - line scanner for the golden vector files and the test counters. */
#include "testlib.h"

int tl_failed_checks = 0;
int tl_passed = 0, tl_failed = 0;

FILE *tl_open_vectors(const char *name) {
    const char *dir = getenv("FP_VECTORS");
    char path[1024];
    snprintf(path, sizeof path, "%s/%s", dir ? dir : "../vectors", name);
    FILE *f = fopen(path, "r");
    if (!f) {
        fprintf(stderr, "cannot open vector file %s (set FP_VECTORS)\n", path);
        exit(2);
    }
    return f;
}

int tl_next_object(FILE *f, tl_line_t *l) {
    while (fgets(l->line, sizeof l->line, f)) {
        const char *p = l->line;
        while (*p == ' ' || *p == '\t') {
            p++;
        }
        if (*p == '{') {
            return 1;
        }
    }
    return 0;
}

static const char *find_value(const tl_line_t *l, const char *key) {
    char pat[128];
    snprintf(pat, sizeof pat, "\"%s\":", key);
    const char *p = strstr(l->line, pat);
    if (!p) {
        return NULL;
    }
    p += strlen(pat);
    while (*p == ' ') {
        p++;
    }
    return p;
}

int tl_get_str(const tl_line_t *l, const char *key, char *out, size_t cap) {
    const char *p = find_value(l, key);
    if (!p || *p != '"') {
        return 0;
    }
    p++;
    size_t n = 0;
    while (*p && *p != '"' && n + 1 < cap) {
        if (*p == '\\' && p[1]) {
            p++;
        }
        out[n++] = *p++;
    }
    out[n] = 0;
    return 1;
}

int tl_get_u64(const tl_line_t *l, const char *key, uint64_t *out) {
    const char *p = find_value(l, key);
    if (!p) {
        return 0;
    }
    *out = strtoull(p, NULL, 10);
    return 1;
}

int tl_get_list(const tl_line_t *l, const char *key, uint64_t *out, int cap) {
    const char *p = find_value(l, key);
    if (!p || *p != '[') {
        return -1;
    }
    p++;
    int n = 0;
    while (*p && *p != ']') {
        while (*p == ' ' || *p == ',') {
            p++;
        }
        if (*p == ']') {
            break;
        }
        char *end;
        unsigned long long v = strtoull(p, &end, 10);
        if (end == p || n >= cap) {
            return -1;
        }
        out[n++] = v;
        p = end;
    }
    return n;
}

size_t tl_unhex(const char *hex, uint8_t *out, size_t cap) {
    size_t n = 0;
    while (hex[0] && hex[1] && n < cap) {
        unsigned v;
        sscanf(hex, "%2x", &v);
        out[n++] = (uint8_t)v;
        hex += 2;
    }
    return n;
}
