/* C ABI test for hardmount's self-tuning controller: the paper's controller (n = 5) loaded
 * from a file exported by Python, driven by closed-loop measurements, against the outputs
 * and final weights of the Python/Rust path (tests/c/make_fixture.py), then bad files, a
 * NaN sample, the guard flags, freeze, weights and checkpoints.
 * Usage: test_controller FIXTURE_DIR */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "hardmount.h"


enum { NR = 6, NS = 6, NA = 6, NW = 72, MAX_SAMPLES = 4000 };

static char dir[1024];

static const char *path_of(const char *name) {
    static char buf[2][1200];
    static int which;
    which ^= 1;
    snprintf(buf[which], sizeof buf[which], "%s/%s", dir, name);
    return buf[which];
}

/* Rows of `cols` comma-separated doubles; returns the number of rows read. */
static int read_csv(const char *name, double *out, int cols, int max_rows) {
    FILE *f = fopen(path_of(name), "r");
    if (!f) return -1;
    int rows = 0;
    while (rows < max_rows) {
        int c = 0;
        for (; c < cols; c++) {
            if (fscanf(f, c ? " ,%lf" : " %lf", &out[rows * cols + c]) != 1) break;
        }
        if (c == 0) break;
        if (c != cols) {
            rows = -1;
            break;
        }
        rows++;
    }
    fclose(f);
    return rows;
}

static unsigned char *read_file(const char *path, size_t *len) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    unsigned char *b = malloc(n > 0 ? (size_t)n : 1);
    *len = b ? fread(b, 1, (size_t)n, f) : 0;
    fclose(f);
    return b;
}

static double rel_err(const double *got, const double *want, int n) {
    double err = 0, scale = 0;
    for (int i = 0; i < n; i++) {
        err = fmax(err, fabs(got[i] - want[i]));
        scale = fmax(scale, fabs(want[i]));
    }
    return scale > 0 ? err / scale : err;
}

static int all_finite(const double *u, int n) {
    for (int i = 0; i < n; i++)
        if (!isfinite(u[i])) return 0;
    return 1;
}

static double in[MAX_SAMPLES * (1 + NR + NS)], want_u[MAX_SAMPLES * (1 + NA)], want_w[NW];
static int n_samples;

static void test_matches_python(void) {
    int32_t st = -1;
    HmController *h = hm_controller_create_from_file(path_of("paper.hmc"), &st);
    CHECK(h != NULL && st == HM_OK, "create_from_file: status %d", st);
    if (!h) return;
    CHECK(hm_controller_n_ref(h) == NR && hm_controller_n_sens(h) == NS && hm_controller_n_act(h) == NA,
          "sizes");
    CHECK(hm_controller_n_weights(h) == NW, "n_weights %zu", hm_controller_n_weights(h));
    CHECK(hm_controller_fs(h) == 6400.0, "fs %g", hm_controller_fs(h));

    static double u_all[MAX_SAMPLES * NA], u_ref[MAX_SAMPLES * NA];
    int bad_status = 0;
    for (int k = 0; k < n_samples; k++) {
        const double *row = &in[k * (1 + NR + NS)];
        if (hm_controller_step(h, row + 1, row + 1 + NR, &u_all[k * NA]) != HM_OK) bad_status++;
        memcpy(&u_ref[k * NA], &want_u[k * (1 + NA) + 1], sizeof(double) * NA);
    }
    CHECK(bad_status == 0, "%d steps failed", bad_status);
    double e = rel_err(u_all, u_ref, n_samples * NA);
    CHECK(e <= 1e-12, "u differs from Python/Rust: %g relative", e);
    double w[NW];
    CHECK(hm_controller_get_weights(h, w, NW) == HM_OK, "get_weights");
    e = rel_err(w, want_w, NW);
    CHECK(e <= 1e-12, "final weights differ from Python/Rust: %g relative", e);
    CHECK(hm_controller_faults_latched(h) == 0, "no fault on good data: %#x", hm_controller_faults_latched(h));

    /* The same bytes from memory give the same controller. */
    size_t len = 0;
    unsigned char *bytes = read_file(path_of("paper.hmc"), &len);
    HmController *g = bytes ? hm_controller_create_from_bytes(bytes, len, &st) : NULL;
    CHECK(g != NULL && st == HM_OK, "create_from_bytes: status %d", st);
    if (g) {
        double u[NA];
        int same = 1;
        for (int k = 0; k < 100; k++) {
            const double *row = &in[k * (1 + NR + NS)];
            hm_controller_step(g, row + 1, row + 1 + NR, u);
            same &= memcmp(u, &u_all[k * NA], sizeof u) == 0;
        }
        CHECK(same, "from bytes differs from from file");
        CHECK(hm_controller_destroy(g) == HM_OK, "destroy");
        /* A destroyed handle is refused, not used (the memory is not reused in between:
           nothing is allocated here; hardmount.h says what stays undefined). */
        double a[NR] = {0}, b[NS] = {0};
        CHECK(hm_controller_step(g, a, b, u) == HM_ERR_HANDLE, "a destroyed handle still steps");
        char msg[256];
        hm_last_error(msg, sizeof msg);
        CHECK(strstr(msg, "not a live controller handle") != NULL, "message: %s", msg);
        CHECK(hm_controller_destroy(g) == HM_ERR_HANDLE, "double destroy is not refused");
    }

    /* Corrupt, truncated and unknown-version files are refused with a clear error. */
    if (bytes && len > 200) {
        char msg[256];
        bytes[150] ^= 0x20;
        CHECK(hm_controller_create_from_bytes(bytes, len, &st) == NULL && st == HM_ERR_FORMAT,
              "corrupt byte: status %d", st);
        hm_last_error(msg, sizeof msg);
        CHECK(strstr(msg, "checksum mismatch") != NULL, "message: %s", msg);
        bytes[150] ^= 0x20;
        CHECK(hm_controller_create_from_bytes(bytes, len - 100, &st) == NULL && st == HM_ERR_FORMAT,
              "truncated: status %d", st);
        hm_last_error(msg, sizeof msg);
        CHECK(strstr(msg, "truncated") != NULL, "message: %s", msg);
        bytes[8] = 99;
        CHECK(hm_controller_create_from_bytes(bytes, len, &st) == NULL && st == HM_ERR_VERSION,
              "version 99: status %d", st);
        hm_last_error(msg, sizeof msg);
        CHECK(strstr(msg, "version 99") != NULL, "message: %s", msg);
        CHECK(strcmp(hm_status_message(HM_ERR_VERSION), "unsupported file format version") == 0,
              "status message");
    }
    free(bytes);
    CHECK(hm_controller_create_from_file(path_of("no-such-file.hmc"), &st) == NULL && st == HM_ERR_IO,
          "missing file: status %d", st);
    hm_controller_destroy(h);
}

static void test_guard_and_state(void) {
    int32_t st = -1;
    HmController *h = hm_controller_create_from_file(path_of("paper.hmc"), &st);
    if (!h) {
        CHECK(0, "create: status %d", st);
        return;
    }
    double u[NA], w[NW], w2[NW];
    for (int k = 0; k < 500; k++) {
        const double *row = &in[k * (1 + NR + NS)];
        hm_controller_step(h, row + 1, row + 1 + NR, u);
    }
    hm_controller_get_weights(h, w, NW);

    /* A NaN sample: HM_OK, a finite output, the flag, no update. */
    double a0[NR], a1[NS];
    memcpy(a0, &in[500 * (1 + NR + NS) + 1], sizeof a0);
    memcpy(a1, &in[500 * (1 + NR + NS) + 1 + NR], sizeof a1);
    a1[2] = NAN;
    CHECK(hm_controller_step(h, a0, a1, u) == HM_OK, "NaN step status");
    CHECK(all_finite(u, NA), "output finite after NaN");
    uint32_t f = hm_controller_faults(h);
    CHECK((f & HM_FAULT_NONFINITE_INPUT) && (f & HM_FAULT_HOLDING), "faults %#x", f);
    hm_controller_get_weights(h, w2, NW);
    CHECK(memcmp(w, w2, sizeof w) == 0, "weights unchanged on a bad sample");
    a1[2] = INFINITY;
    a0[0] = -INFINITY;
    hm_controller_step(h, a0, a1, u);
    CHECK(all_finite(u, NA), "output finite after inf");

    /* Good data again: the current flags clear, the latched ones stay until cleared. */
    for (int k = 501; k < 700; k++) {
        const double *row = &in[k * (1 + NR + NS)];
        hm_controller_step(h, row + 1, row + 1 + NR, u);
    }
    HmStatus s;
    CHECK(hm_controller_status(h, &s) == HM_OK, "status");
    CHECK(s.faults == 0 && s.recovering == 0, "faults %#x, recovering %d", s.faults, s.recovering);
    CHECK(s.faults_latched & HM_FAULT_NONFINITE_INPUT, "latched %#x", s.faults_latched);
    CHECK(s.bad_samples == 2 && s.samples == 701, "bad %llu samples %llu",
          (unsigned long long)s.bad_samples, (unsigned long long)s.samples);
    CHECK(hm_controller_clear_faults(h) == HM_OK && hm_controller_faults_latched(h) == 0, "clear");

    /* Freeze keeps the weights bit for bit; resume adapts again. */
    hm_controller_get_weights(h, w, NW);
    CHECK(hm_controller_freeze(h) == HM_OK, "freeze");
    for (int k = 700; k < 800; k++) {
        const double *row = &in[k * (1 + NR + NS)];
        hm_controller_step(h, row + 1, row + 1 + NR, u);
    }
    hm_controller_get_weights(h, w2, NW);
    CHECK(memcmp(w, w2, sizeof w) == 0, "frozen weights changed");
    CHECK(hm_controller_resume(h) == HM_OK, "resume");
    for (int k = 800; k < 900; k++) {
        const double *row = &in[k * (1 + NR + NS)];
        hm_controller_step(h, row + 1, row + 1 + NR, u);
    }
    hm_controller_get_weights(h, w2, NW);
    CHECK(memcmp(w, w2, sizeof w) != 0, "resumed weights did not adapt");

    /* Checkpoint: save, spoil the weights, load them back. */
    const char *ck = path_of("weights.hmw");
    remove(ck);
    CHECK(hm_checkpoint_save(h, ck) == HM_OK, "checkpoint save");
    hm_controller_get_weights(h, w, NW);
    double zeros[NW] = {0};
    CHECK(hm_controller_set_weights(h, zeros, NW) == HM_OK, "set_weights");
    CHECK(hm_controller_set_weights(h, zeros, NW - 1) == HM_ERR_DIMENSION, "set_weights length");
    zeros[5] = NAN;
    CHECK(hm_controller_set_weights(h, zeros, NW) == HM_ERR_NONFINITE, "set_weights NaN");
    /* Finite but absurd weights given directly: refused as a file's are, nothing changed. */
    zeros[5] = 1e300;
    CHECK(hm_controller_set_weights(h, zeros, NW) == HM_ERR_CONFIG, "set_weights absurd");
    {
        char m[256];
        hm_last_error(m, sizeof m);
        CHECK(strstr(m, "max_w_norm") != NULL, "set_weights absurd message: %s", m);
    }
    hm_controller_get_weights(h, w2, NW);
    CHECK(w2[5] == 0.0, "weights changed by refused set_weights");
    zeros[5] = 0.0;
    CHECK(hm_checkpoint_load(h, ck) == HM_OK, "checkpoint load");
    hm_controller_get_weights(h, w2, NW);
    CHECK(memcmp(w, w2, sizeof w) == 0, "checkpoint weights differ");
    CHECK(hm_checkpoint_save(h, ck) == HM_OK, "checkpoint save over the old one");
    /* Finite but absurd weights (1e300 w0) in a well-formed checkpoint: refused, unchanged. */
    char msg[256];
    CHECK(hm_checkpoint_load(h, path_of("absurd.hmw")) == HM_ERR_CONFIG, "absurd checkpoint loaded");
    hm_last_error(msg, sizeof msg);
    CHECK(strstr(msg, "max_w_norm") != NULL && strchr(msg, '\n') == NULL, "message: %s", msg);
    hm_controller_get_weights(h, w2, NW);
    CHECK(memcmp(w, w2, sizeof w) == 0, "weights changed by a refused checkpoint");
    CHECK(hm_checkpoint_load(h, path_of("paper.hmc")) == HM_ERR_FORMAT, "controller file as checkpoint");

    CHECK(hm_controller_reset(h) == HM_OK, "reset");
    CHECK(hm_controller_status(h, &s) == HM_OK && s.samples == 0 && s.faults_latched == 0, "after reset");

    /* NULL everywhere. */
    CHECK(hm_controller_step(NULL, a0, a1, u) == HM_ERR_NULL, "step NULL handle");
    CHECK(hm_controller_step(h, NULL, a1, u) == HM_ERR_NULL, "step NULL a0");
    CHECK(hm_controller_step(h, a0, a1, NULL) == HM_ERR_NULL, "step NULL u");
    CHECK(hm_controller_get_weights(h, NULL, NW) == HM_ERR_NULL, "get_weights NULL");
    CHECK(hm_controller_freeze(NULL) == HM_ERR_NULL, "freeze NULL");
    CHECK(hm_checkpoint_save(h, NULL) == HM_ERR_NULL, "checkpoint NULL path");
    CHECK(hm_controller_faults(NULL) == 0 && hm_controller_n_weights(NULL) == 0, "getters NULL");
    CHECK(hm_controller_create_from_file(NULL, &st) == NULL && st == HM_ERR_NULL, "create NULL path");
    /* A controller file of finite but absurd weights (they drove |u| to 1e305): refused. */
    CHECK(hm_controller_create_from_file(path_of("absurd.hmc"), &st) == NULL && st == HM_ERR_CONFIG,
          "absurd weights: status %d", st);
    char why[256];
    hm_last_error(why, sizeof why);
    CHECK(strstr(why, "||w||_2") != NULL && strstr(why, "max_w_norm") != NULL, "message: %s", why);
    hm_controller_destroy(NULL);
    hm_controller_destroy(h);
}

/* A 1x1x1 controller of the paper's structure, given entry by entry, with an actuator limit. */
static void test_from_spec(void) {
    const double sec[6] = {0.5, 0.1, 0.0, 1.0, -0.5, 0.0};
    const double mix_a[1] = {0.5}, mix_b[3] = {1.0, 0.5, 0.1}, mix_c[1] = {1.0}, mix_d[3] = {0.1, 0, 0};
    const double w0[2] = {0.3, -0.2}, u_max[1] = {0.05};
    HmGuardParams g;
    CHECK(hm_guard_defaults(&g) == HM_OK && g.u_max == NULL && g.recover_after == 64, "guard defaults");
    g.u_max = u_max;
    g.on_bad_data = HM_BAD_DATA_HOLD;
    HmSpec *s = NULL;
    int ok = hm_spec_create(&s) == HM_OK;
    ok &= hm_spec_set_count(s, "n_ref", 1) == HM_OK && hm_spec_set_count(s, "n_sens", 1) == HM_OK &&
          hm_spec_set_count(s, "n_act", 1) == HM_OK;
    ok &= hm_spec_set_scalar(s, "beta", 0.5) == HM_OK && hm_spec_set_scalar(s, "mu_bar", 0.01) == HM_OK &&
          hm_spec_set_scalar(s, "eps", 1e-3) == HM_OK;
    ok &= hm_spec_set_array(s, "h_sos", sec, 1, 6) == HM_OK && hm_spec_set_array(s, "n_sos", sec, 1, 6) == HM_OK;
    for (int k = 0; k < 3; k++) ok &= hm_spec_push_array(s, "deriv_sos", sec, 1, 6) == HM_OK;
    ok &= hm_spec_set_array(s, "mix_a", mix_a, 1, 1) == HM_OK && hm_spec_set_array(s, "mix_b", mix_b, 1, 3) == HM_OK &&
          hm_spec_set_array(s, "mix_c", mix_c, 1, 1) == HM_OK && hm_spec_set_array(s, "mix_d", mix_d, 1, 3) == HM_OK;
    CHECK(ok, "spec entries");
    HmController *h = NULL;
    int32_t st = hm_spec_build_controller(s, &g, w0, 2, 1000.0, &h);
    CHECK(h != NULL && st == HM_OK, "build from the spec: status %d", st);
    if (!h) {
        hm_spec_destroy(s);
        return;
    }
    double u = 0, last = 0;
    int within = 1, saturated = 0;
    for (int k = 0; k < 300; k++) {
        double a0 = sin(0.1 * k), a1 = 0.3 * cos(0.07 * k);
        hm_controller_step(h, &a0, &a1, &u);
        within &= fabs(u) <= 0.05;
        saturated += (hm_controller_faults(h) & HM_FAULT_SATURATED) != 0;
        last = u;
    }
    CHECK(within, "output beyond u_max");
    CHECK(saturated > 0, "never saturated");
    double nan = NAN, a1 = 0.1;
    hm_controller_step(h, &nan, &a1, &u);
    CHECK(u == last, "hold policy: %g vs %g", u, last);
    hm_controller_destroy(h);
    h = NULL;
    CHECK(hm_spec_set_scalar(s, "mu_bar", 3.0) == HM_OK, "mu_bar 3 is set");
    st = hm_spec_build_controller(s, &g, w0, 2, 1000.0, &h);
    CHECK(h == NULL && st == HM_ERR_CONFIG, "mu_bar 3: status %d", st);
    char msg[256];
    size_t need = hm_last_error(msg, sizeof msg);
    CHECK(need > 1 && strstr(msg, "mu_bar") != NULL, "message: %s", msg);
    hm_spec_destroy(s);
}

/* The kernel path: named, forced to scalar and back; the paper's controller on the scalar path
 * agrees with the fixture (written on the dispatched path) to rounding. */
static void test_kernel_paths(void) {
    const char *best = hm_kernel_path();
    CHECK(!strcmp(best, "avx512") || !strcmp(best, "avx2") || !strcmp(best, "scalar"), "path %s", best);
    CHECK(hm_set_kernel_path("scalar") == HM_OK && !strcmp(hm_kernel_path(), "scalar"), "force scalar");
    int32_t st = -1;
    HmController *h = hm_controller_create_from_file(path_of("paper.hmc"), &st);
    if (h) {
        static double u_all[MAX_SAMPLES * NA], u_ref[MAX_SAMPLES * NA];
        for (int k = 0; k < n_samples; k++) {
            const double *row = &in[k * (1 + NR + NS)];
            hm_controller_step(h, row + 1, row + 1 + NR, &u_all[k * NA]);
            memcpy(&u_ref[k * NA], &want_u[k * (1 + NA) + 1], sizeof(double) * NA);
        }
        double e = rel_err(u_all, u_ref, n_samples * NA);
        /* Not 1e-12: the paths differ by 8e-12 of max |u| on this controller (mu_bar = 0.05), and
       perturbing the measured a1 by one ulp alone moves u by up to 2.4e-12 (docs/kernel.md). */
    CHECK(e <= 5e-11, "u on the scalar path differs from the fixture: %g relative", e);
        hm_controller_destroy(h);
    }
    CHECK(hm_set_kernel_path("auto") == HM_OK && !strcmp(hm_kernel_path(), best), "back to auto");
    char msg[256];
    CHECK(hm_set_kernel_path("sse") == HM_ERR_CONFIG, "an unknown path is refused");
    hm_last_error(msg, sizeof msg);
    CHECK(strstr(msg, "\"sse\"") != NULL && strstr(msg, "\"scalar\"") != NULL, "message: %s", msg);
    CHECK(hm_set_kernel_path(NULL) == HM_ERR_NULL, "NULL is refused");
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s FIXTURE_DIR\n", argv[0]);
        return 2;
    }
    snprintf(dir, sizeof dir, "%s", argv[1]);
    n_samples = read_csv("inputs.csv", in, 1 + NR + NS, MAX_SAMPLES);
    int nu = read_csv("expected_u.csv", want_u, 1 + NA, MAX_SAMPLES);
    int nw = read_csv("expected_w.csv", want_w, 1, NW);
    CHECK(n_samples > 900 && nu == n_samples && nw == NW, "fixture: %d inputs, %d outputs, %d weights",
          n_samples, nu, nw);
    if (n_samples > 900 && nu == n_samples && nw == NW) {
        test_matches_python();
        test_guard_and_state();
        test_kernel_paths();
    }
    test_from_spec();
    printf("controller: %d passed, %d failed\n", passed, failed);
    return failed != 0;
}
