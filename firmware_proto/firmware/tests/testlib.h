/* testlib.h - a tiny test runner for the host-native firmware tests (no dependencies).
 *
 * CHECK(cond, fmt, ...) records a failure with its location; each TEST function is run
 * by RUN(name); the program prints "N passed, N failed" and exits non-zero on failure.
 */
#ifndef TESTLIB_H
#define TESTLIB_H

#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

extern int tl_failed_checks;
extern int tl_passed, tl_failed;

#define CHECK(cond, ...)                                                                 \
    do {                                                                                 \
        if (!(cond)) {                                                                   \
            tl_failed_checks++;                                                          \
            fprintf(stderr, "  %s:%d: CHECK(%s) failed: ", __FILE__, __LINE__, #cond);   \
            fprintf(stderr, __VA_ARGS__);                                                \
            fputc('\n', stderr);                                                         \
        }                                                                                \
    } while (0)

#define RUN(fn)                                                                          \
    do {                                                                                 \
        int before_ = tl_failed_checks;                                                  \
        fn();                                                                            \
        if (tl_failed_checks == before_) {                                               \
            tl_passed++;                                                                 \
        } else {                                                                         \
            tl_failed++;                                                                 \
            fprintf(stderr, "FAILED %s\n", #fn);                                         \
        }                                                                                \
    } while (0)

/* Vector files: one JSON object per line (firmware_proto/vectors/generate.py). */
typedef struct {
    char line[16384];
} tl_line_t;

/* Path of a vector file: $FP_VECTORS/name (default ../vectors/name). */
FILE *tl_open_vectors(const char *name);
/* Next object line of a vector file; 0 at the end. */
int tl_next_object(FILE *f, tl_line_t *l);
/* The string value of "key" (copied into out), 0 if missing. */
int tl_get_str(const tl_line_t *l, const char *key, char *out, size_t cap);
/* The integer value of "key". */
int tl_get_u64(const tl_line_t *l, const char *key, uint64_t *out);
/* The integer list of "key" into out (capacity cap); returns the count or -1. */
int tl_get_list(const tl_line_t *l, const char *key, uint64_t *out, int cap);
/* Hex string to bytes; returns the byte count. */
size_t tl_unhex(const char *hex, uint8_t *out, size_t cap);

#endif
