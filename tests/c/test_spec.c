/* C ABI test of the spec builder (hm_spec_*): controllers of other bases and update
 * algorithms than the paper's built from C, stepped, and checked bit for bit against the
 * same specs loaded from controller files written by Python (tests/c/make_fixture.py:
 * tapped_fxlms.hmc, laguerre_mfxrls.hmc); then the builder's refusals.
 * Usage: test_spec FIXTURE_DIR */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "check.h"
#include "hardmount.h"

enum { N = 2, STEPS = 500 };

static char dir[1024];

static const char *path_of(const char *name) {
    static char buf[1200];
    snprintf(buf, sizeof buf, "%s/%s", dir, name);
    return buf;
}

static const char *last_error(void) {
    static char msg[1024];
    hm_last_error(msg, sizeof msg);
    return msg;
}

/* The secondary-path model of the fixture: (n_sens, n_act, 1 section, 6). */
static double sec[N][N][1][6];
static const size_t sec_shape[4] = {N, N, 1, 6};

static void fill_sec(void) {
    for (int s = 0; s < N; s++)
        for (int j = 0; j < N; j++) {
            const double row[6] = {s == j ? 1.0 : 0.25, 0.5, 0.0, 1.0, -0.5, 0.0};
            memcpy(sec[s][j][0], row, sizeof row);
        }
}

/* The entries every controller here shares. */
static int common(HmSpec *s, double mu_bar, double eps) {
    int bad = 0;
    bad |= hm_spec_set_count(s, "n_ref", N);
    bad |= hm_spec_set_count(s, "n_sens", N);
    bad |= hm_spec_set_count(s, "n_act", N);
    bad |= hm_spec_set_scalar(s, "mu_bar", mu_bar);
    bad |= hm_spec_set_scalar(s, "eps", eps);
    bad |= hm_spec_set_array_nd(s, "sec_sos", &sec[0][0][0][0], sec_shape, 4);
    return bad;
}

static HmSpec *tapped_fxlms(void) {
    HmSpec *s = NULL;
    CHECK(hm_spec_create(&s) == HM_OK && s != NULL, "create: %s", last_error());
    if (!s) return NULL;
    int bad = common(s, 0.1, 1e-3);
    bad |= hm_spec_set_text(s, "basis", "tapped_delay");
    bad |= hm_spec_set_text(s, "update", "fxlms");
    bad |= hm_spec_set_count(s, "fir_taps", 4);
    CHECK(bad == 0, "tapped_fxlms entries: %s", last_error());
    return s;
}

static HmSpec *laguerre_mfxrls(void) {
    HmSpec *s = NULL;
    CHECK(hm_spec_create(&s) == HM_OK && s != NULL, "create: %s", last_error());
    if (!s) return NULL;
    const double fb_sos[6] = {0.5, 0.0, 0.0, 1.0, -0.25, 0.0};
    const double fb_gain[N * N] = {1.0, 0.0, 0.0, 1.0};
    int bad = common(s, 0.5, 1e-2);
    bad |= hm_spec_set_text(s, "basis", "laguerre");
    bad |= hm_spec_set_text(s, "update", "mfxrls");
    bad |= hm_spec_set_scalar(s, "laguerre_pole", 0.5);
    bad |= hm_spec_set_count(s, "laguerre_order", 3);
    bad |= hm_spec_set_scalar(s, "rls_forgetting", 0.999);
    bad |= hm_spec_set_scalar(s, "rls_p0", 100.0);
    bad |= hm_spec_set_array(s, "fb_sos", fb_sos, 1, 6);
    bad |= hm_spec_set_array(s, "fb_gain", fb_gain, N, N);
    CHECK(bad == 0, "laguerre_mfxrls entries: %s", last_error());
    return s;
}

/* Reproducible inputs in [-1, 1). */
static double noise(unsigned long long *x) {
    *x = *x * 6364136223846793005ULL + 1442695040888963407ULL;
    return (double)(*x >> 11) / 4503599627370496.0 - 1.0;
}

/* Step the controller built from `s` (initial weights 0.05, as in the fixture) and the one
 * loaded from `file` on the same inputs: finite outputs, identical bit for bit. */
static void built_equals_file(const char *what, HmSpec *s, const char *file, size_t n_weights) {
    HmController *built = NULL, *loaded;
    double w0[64];
    for (int i = 0; i < 64; i++) w0[i] = 0.05;
    int32_t st = hm_spec_build_controller(s, NULL, w0, n_weights, 1000.0, &built);
    CHECK(st == HM_OK && built != NULL, "%s: build: status %d: %s", what, st, last_error());
    loaded = hm_controller_create_from_file(path_of(file), &st);
    CHECK(st == HM_OK && loaded != NULL, "%s: load %s: status %d: %s", what, file, st, last_error());
    if (!built || !loaded) {
        hm_controller_destroy(built);
        hm_controller_destroy(loaded);
        return;
    }
    CHECK(hm_controller_n_weights(built) == n_weights, "%s: n_weights %zu", what,
          hm_controller_n_weights(built));
    CHECK(hm_controller_fs(built) == 1000.0, "%s: fs %g", what, hm_controller_fs(built));
    unsigned long long x = 7;
    int finite = 1, same = 1, ok = 1;
    double peak = 0;
    for (int k = 0; k < STEPS; k++) {
        double a0[N], a1[N], u[N], v[N];
        for (int i = 0; i < N; i++) a0[i] = noise(&x), a1[i] = noise(&x);
        ok &= hm_controller_step(built, a0, a1, u) == HM_OK;
        ok &= hm_controller_step(loaded, a0, a1, v) == HM_OK;
        for (int i = 0; i < N; i++) {
            finite &= isfinite(u[i]) != 0;
            peak = fmax(peak, fabs(u[i]));
        }
        same &= memcmp(u, v, sizeof u) == 0;
    }
    CHECK(ok, "%s: a step failed", what);
    CHECK(finite, "%s: an output is not finite", what);
    CHECK(peak > 0, "%s: the output stayed zero", what);
    CHECK(same, "%s: built and loaded controllers differ", what);
    double w[64], v[64];
    CHECK(n_weights <= 64 && hm_controller_get_weights(built, w, n_weights) == HM_OK &&
              hm_controller_get_weights(loaded, v, n_weights) == HM_OK,
          "%s: get_weights", what);
    CHECK(memcmp(w, v, sizeof(double) * n_weights) == 0, "%s: weights differ", what);
    /* RECOVERING: adaptation waits for recover_after good samples after the start. */
    uint32_t faults = hm_controller_faults_latched(built) & ~HM_FAULT_RECOVERING;
    CHECK(faults == 0, "%s: faults %#x", what, faults);
    hm_controller_destroy(built);
    hm_controller_destroy(loaded);
}

static void refusals(void) {
    HmSpec *s = tapped_fxlms();
    if (!s) return;
    int32_t st = hm_spec_set_count(s, "fir_tap", 4);
    CHECK(st == HM_ERR_ARGUMENT, "unknown name: status %d", st);
    CHECK(strstr(last_error(), "unknown argument \"fir_tap\"; the controller takes n_ref") != NULL,
          "unknown name: %s", last_error());
    CHECK(strstr(last_error(), "fir_taps") != NULL, "the known names: %s", last_error());

    st = hm_spec_set_scalar(s, "fir_taps", 4.0);
    CHECK(st == HM_ERR_ARGUMENT, "wrong kind: status %d", st);
    CHECK(strstr(last_error(), "fir_taps is a count") != NULL, "wrong kind: %s", last_error());
    st = hm_spec_push_array(s, "sec_sos", &sec[0][0][0][0], 1, 6);
    CHECK(st == HM_ERR_ARGUMENT && strstr(last_error(), "sec_sos is an array, not a list") != NULL,
          "push to an array: status %d: %s", st, last_error());

    /* The refused calls changed nothing: it still builds. */
    HmController *c = NULL;
    CHECK(hm_spec_build_controller(s, NULL, NULL, 0, 0.0, &c) == HM_OK && c != NULL,
          "still builds: %s", last_error());
    CHECK(hm_controller_fs(c) == 0.0, "fs 0: unknown");
    hm_controller_destroy(c);

    /* An argument of another basis: refused when built, nothing made. */
    CHECK(hm_spec_set_text(s, "basis", "laguerre") == HM_OK, "set basis");
    CHECK(hm_spec_set_scalar(s, "laguerre_pole", 0.5) == HM_OK, "set pole");
    CHECK(hm_spec_set_count(s, "laguerre_order", 2) == HM_OK, "set order");
    c = NULL;
    st = hm_spec_build_controller(s, NULL, NULL, 0, 0.0, &c);
    CHECK(st == HM_ERR_ARGUMENT && c == NULL, "other algorithm: status %d", st);
    CHECK(strcmp(last_error(), "fir_taps is not an argument of basis=\"laguerre\" with update=\"fxlms\"") == 0,
          "other algorithm: %s", last_error());

    /* An unknown algorithm, a missing entry, a wrong shape, wrong initial weights. */
    CHECK(hm_spec_set_text(s, "basis", "wavelet") == HM_OK, "set basis");
    st = hm_spec_build_controller(s, NULL, NULL, 0, 0.0, &c);
    CHECK(st == HM_ERR_CONFIG && strstr(last_error(), "unknown basis; this build knows \"generalized_fir\"") != NULL,
          "unknown basis: status %d: %s", st, last_error());
    HmSpec *t = NULL;
    hm_spec_create(&t);
    hm_spec_set_count(t, "n_ref", 2);
    st = hm_spec_build_controller(t, NULL, NULL, 0, 0.0, &c);
    CHECK(st == HM_ERR_CONFIG && strstr(last_error(), "\"n_sens\" is missing") != NULL,
          "missing entry: status %d: %s", st, last_error());
    hm_spec_destroy(t);
    hm_spec_destroy(s);
    s = tapped_fxlms();
    hm_spec_set_array(s, "sec_sos", &sec[0][0][0][0], 4, 6);
    st = hm_spec_build_controller(s, NULL, NULL, 0, 0.0, &c);
    CHECK(st == HM_ERR_DIMENSION && strstr(last_error(), "sec_sos") != NULL,
          "wrong shape: status %d: %s", st, last_error());
    hm_spec_set_array_nd(s, "sec_sos", &sec[0][0][0][0], sec_shape, 4);
    double w0[3] = {0};
    st = hm_spec_build_controller(s, NULL, w0, 3, 0.0, &c);
    CHECK(st == HM_ERR_CONFIG && strstr(last_error(), "w0") != NULL, "w0 of 3: status %d: %s", st,
          last_error());
    HmGuardParams g;
    hm_guard_defaults(&g);
    g.cost_ratio = 0.5;
    st = hm_spec_build_controller(s, &g, NULL, 0, 0.0, &c);
    CHECK(st == HM_ERR_CONFIG && strstr(last_error(), "cost_ratio") != NULL, "guard: status %d: %s", st,
          last_error());

    /* NULL pointers and a destroyed handle. */
    CHECK(hm_spec_set_count(s, NULL, 1) == HM_ERR_NULL, "NULL name");
    CHECK(hm_spec_set_text(s, "basis", NULL) == HM_ERR_NULL, "NULL text");
    CHECK(hm_spec_set_array(s, "fb_gain", NULL, 2, 2) == HM_ERR_NULL, "NULL data");
    CHECK(hm_spec_build_controller(s, NULL, NULL, 0, 0.0, NULL) == HM_ERR_NULL, "NULL out");
    CHECK(hm_spec_create(NULL) == HM_ERR_NULL, "NULL create");
    CHECK(hm_spec_set_count(NULL, "n_ref", 1) == HM_ERR_NULL, "NULL spec");
    CHECK(hm_spec_destroy(s) == HM_OK, "destroy");
    CHECK(hm_spec_set_count(s, "n_ref", 1) == HM_ERR_HANDLE, "destroyed spec");
    CHECK(strstr(last_error(), "not a live spec handle") != NULL, "destroyed: %s", last_error());
    CHECK(hm_spec_destroy(s) == HM_ERR_HANDLE, "double destroy");
    CHECK(hm_spec_destroy(NULL) == HM_OK, "destroy NULL");
    CHECK(strcmp(hm_status_message(HM_ERR_ARGUMENT), "unknown status") != 0, "status message");
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s FIXTURE_DIR\n", argv[0]);
        return 2;
    }
    snprintf(dir, sizeof dir, "%s", argv[1]);
    fill_sec();
    HmSpec *s = tapped_fxlms();
    if (s) built_equals_file("tapped_delay + fxlms", s, "tapped_fxlms.hmc", N * N * 4);
    hm_spec_destroy(s);
    s = laguerre_mfxrls();
    if (s) built_equals_file("laguerre + mfxrls", s, "laguerre_mfxrls.hmc", N * N * 3);
    hm_spec_destroy(s);
    refusals();
    printf("spec: %d passed, %d failed\n", passed, failed);
    return failed != 0;
}
