/* step_controller: run a hardmount controller file on recorded sensor frames.
 *
 * Usage: step_controller CONTROLLER_FILE < frames.csv > u.csv
 *
 * CONTROLLER_FILE is what `hardmount export` (or hardmount.export.export_controller) writes.
 * Each line of stdin is one sample: the n_ref floor sensors a0, then the n_sens platform
 * sensors a1, separated by commas (blank lines and lines starting with '#' are skipped).
 * Each line of stdout is that sample's n_act actuator outputs u, comma-separated, printed
 * with 17 significant digits so that they read back as the same doubles. On success one
 * summary line goes to stderr; on any error one line saying what went wrong goes to
 * stderr and the exit status is 1 (2 for a wrong command line).
 *
 * Build against the installed library (see examples/c/README.md):
 *   cc -std=c99 step_controller.c $(pkg-config --cflags --libs hardmount) -o step_controller
 *
 * This is plain C99 with no dependency but hardmount.h: copy it and replace the stdin loop by
 * your real-time loop (read the sensors, hm_controller_step, write the actuators), keeping
 * the loading, the dimension queries and the error checks as they are.
 */
#include <errno.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "hardmount.h"

/* Longest input line accepted: 128 channels (the file format's limit is 64 of each kind) of
 * up to 25 characters and a separator each, with room to spare. */
enum { LINE_MAX_CHARS = 8192 };

static const char *prog = "step_controller";

/* The library's message for the last failed call on this thread (one line, truncated to
 * fit `buf`), or the status code's description when there is none. */
static const char *library_error(int32_t status, char *buf, size_t len) {
    if (hm_last_error(buf, len) <= 1) {
        snprintf(buf, len, "%s", hm_status_message(status));
    }
    for (char *p = buf; *p; p++) {
        if (*p == '\n' || *p == '\r') *p = ' ';
    }
    return buf;
}

/* Parse exactly `n` comma-separated doubles from `line` into `out`. Returns 0, or -1 with a
 * description of the first problem in `why`. */
static int parse_frame(const char *line, double *out, size_t n, char *why, size_t why_len) {
    const char *p = line;
    for (size_t i = 0; i < n; i++) {
        char *end;
        errno = 0;
        double v = strtod(p, &end);
        if (end == p) {
            snprintf(why, why_len, "value %zu of %zu is missing or not a number", i + 1, n);
            return -1;
        }
        if (errno == ERANGE && (v > 1.0 || v < -1.0)) {
            snprintf(why, why_len, "value %zu is out of the range of a double", i + 1);
            return -1;
        }
        out[i] = v; /* NaN and infinities are passed on: the guard rails handle them. */
        p = end;
        while (*p == ' ' || *p == '\t') p++;
        if (i + 1 < n) {
            if (*p != ',') {
                snprintf(why, why_len, "expected %zu comma-separated values, found %zu", n, i + 1);
                return -1;
            }
            p++;
        }
    }
    while (*p == ' ' || *p == '\t' || *p == '\r' || *p == '\n') p++;
    if (*p != '\0') {
        snprintf(why, why_len, "expected %zu comma-separated values, found more", n);
        return -1;
    }
    return 0;
}

/* Report an error on one line of stderr; returns the exit status 1. */
static int fail(const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, "%s: ", prog);
    vfprintf(stderr, fmt, ap);
    fputc('\n', stderr);
    va_end(ap);
    return 1;
}

int main(int argc, char **argv) {
    if (argc != 2 || argv[1][0] == '\0') {
        fprintf(stderr, "usage: %s CONTROLLER_FILE < frames.csv > u.csv (a0 then a1 on each line)\n",
                prog);
        return 2;
    }
    const char *path = argv[1];
    char msg[512];

    int32_t status = HM_OK;
    HmController *ctrl = hm_controller_create_from_file(path, &status);
    if (ctrl == NULL) {
        return fail("cannot load controller file %s: %s", path, library_error(status, msg, sizeof msg));
    }

    /* The dimensions come from the file: nothing here is specific to one isolator. */
    const size_t n_ref = hm_controller_n_ref(ctrl);
    const size_t n_sens = hm_controller_n_sens(ctrl);
    const size_t n_act = hm_controller_n_act(ctrl);
    const size_t n_in = n_ref + n_sens;
    double *frame = malloc(n_in * sizeof *frame);
    double *u = malloc(n_act * sizeof *u);
    char *line = malloc(LINE_MAX_CHARS);
    int rc = 0;
    if (frame == NULL || u == NULL || line == NULL) {
        rc = fail("out of memory");
        goto done;
    }

    unsigned long line_no = 0, samples = 0;
    while (fgets(line, LINE_MAX_CHARS, stdin) != NULL) {
        line_no++;
        size_t len = strlen(line);
        if (len > 0 && line[len - 1] != '\n' && !feof(stdin)) {
            rc = fail("stdin: line %lu is longer than %d characters", line_no, LINE_MAX_CHARS - 2);
            goto done;
        }
        const char *p = line;
        while (*p == ' ' || *p == '\t') p++;
        if (*p == '#' || *p == '\n' || *p == '\r' || *p == '\0') continue;

        char why[160];
        if (parse_frame(p, frame, n_in, why, sizeof why) != 0) {
            rc = fail("stdin: line %lu: %s (%zu a0 then %zu a1 values)", line_no, why, n_ref, n_sens);
            goto done;
        }
        status = hm_controller_step(ctrl, frame, frame + n_ref, u);
        if (status != HM_OK) {
            rc = fail("stdin: line %lu: hm_controller_step failed: %s", line_no,
                      library_error(status, msg, sizeof msg));
            goto done;
        }
        int written = 1;
        for (size_t i = 0; i < n_act && written; i++) {
            written = printf(i ? ",%.17g" : "%.17g", u[i]) > 0;
        }
        if (!written || putchar('\n') == EOF) {
            rc = fail("cannot write the outputs to stdout: %s", strerror(errno));
            goto done;
        }
        samples++;
    }
    if (ferror(stdin)) {
        rc = fail("cannot read stdin: %s", strerror(errno));
        goto done;
    }
    if (fflush(stdout) != 0 || ferror(stdout)) {
        rc = fail("cannot write the outputs to stdout: %s", strerror(errno));
        goto done;
    }

    HmStatus st;
    status = hm_controller_status(ctrl, &st);
    if (status != HM_OK) {
        rc = fail("hm_controller_status failed: %s", library_error(status, msg, sizeof msg));
        goto done;
    }
    /* Fault bits are the HM_FAULT_* flags of hardmount.h (docs/guard-rails.md). */
    fprintf(stderr,
            "%s: hardmount %s, %s kernels, %zu a0 + %zu a1 -> %zu u at %g Hz: %lu samples, "
            "%llu bad, %llu saturated, %llu rollbacks, faults latched 0x%x\n",
            prog, hm_version(), hm_kernel_path(), n_ref, n_sens, n_act, hm_controller_fs(ctrl),
            samples, (unsigned long long)st.bad_samples, (unsigned long long)st.saturated_samples,
            (unsigned long long)st.rollbacks, (unsigned)st.faults_latched);

done:
    free(line);
    free(u);
    free(frame);
    status = hm_controller_destroy(ctrl);
    if (status != HM_OK && rc == 0) {
        rc = fail("hm_controller_destroy failed: %s", library_error(status, msg, sizeof msg));
    }
    return rc;
}
