/* C ABI test for hardmount: a damped resonator through hm_ss_* against its closed form;
 * every failure's hm_last_error; destroyed, double-destroyed and foreign handles. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "check.h"
#include "hardmount.h"


/* Poles r e^{+-j theta}: x1[k+1] = 2 r cos(theta) x1 - r^2 x2 + u, x2[k+1] = x1.
 * Outputs y0 = x1, y1 = x2 + 0.5 u. Impulse response in closed form:
 * h0[k] = r^(k-1) sin(k theta) / sin(theta), h1[k] = h0[k-1] (k >= 1), h1[0] = 0.5. */
enum { N = 2, P = 1, Q = 2, STEPS = 300 };
static const double R = 0.95, THETA = 0.3;

static double h0(int k) { return k < 1 ? 0.0 : pow(R, k - 1) * sin(k * THETA) / sin(THETA); }

static void resonator(double a[N * N], double b[N * P], double c[Q * N], double d[Q * P]) {
    const double a_[] = {2 * R * cos(THETA), -R * R, 1, 0}, b_[] = {1, 0};
    const double c_[] = {1, 0, 0, 1}, d_[] = {0, 0.5};
    memcpy(a, a_, sizeof a_), memcpy(b, b_, sizeof b_);
    memcpy(c, c_, sizeof c_), memcpy(d, d_, sizeof d_);
}

static void test_impulse_response(void) {
    double a[N * N], b[N * P], c[Q * N], d[Q * P];
    resonator(a, b, c, d);
    int32_t status = -1;
    HmStateSpace *h = hm_ss_create(N, P, Q, a, b, c, d, &status);
    CHECK(h != NULL && status == HM_OK, "create: status %d", status);
    if (!h) return;

    double x[N] = {0, 0}; /* the recursion itself, written out */
    double worst_rec = 0, worst_closed = 0;
    for (int pass = 0; pass < 2; pass++) { /* second pass checks hm_ss_reset */
        x[0] = x[1] = 0;
        for (int k = 0; k < STEPS; k++) {
            double u = k == 0 ? 1.0 : 0.0, y[Q];
            int32_t s = hm_ss_step(h, &u, y);
            if (s != HM_OK) {
                CHECK(0, "step %d: status %d", k, s);
                break;
            }
            double r0 = c[0] * x[0] + c[1] * x[1] + d[0] * u;
            double r1 = c[2] * x[0] + c[3] * x[1] + d[1] * u;
            double x0 = a[0] * x[0] + a[1] * x[1] + b[0] * u;
            x[1] = a[2] * x[0] + a[3] * x[1] + b[1] * u;
            x[0] = x0;
            worst_rec = fmax(worst_rec, fmax(fabs(y[0] - r0), fabs(y[1] - r1)));
            double c1 = k == 0 ? 0.5 : h0(k - 1);
            worst_closed = fmax(worst_closed, fmax(fabs(y[0] - h0(k)), fabs(y[1] - c1)));
        }
        CHECK(worst_rec <= 1e-12, "pass %d: recursion error %g", pass, worst_rec);
        CHECK(worst_closed <= 1e-12, "pass %d: closed-form error %g", pass, worst_closed);
        CHECK(hm_ss_reset(h) == HM_OK, "reset");
    }
    hm_ss_destroy(h);
}

static void test_errors(void) {
    double a[N * N], b[N * P], c[Q * N], d[Q * P], u = 1.0, y[Q] = {42, 42};
    resonator(a, b, c, d);
    int32_t status = -1;

    CHECK(hm_ss_create(N, P, Q, NULL, b, c, d, &status) == NULL && status == HM_ERR_NULL,
          "NULL a: status %d", status);
    a[3] = NAN;
    CHECK(hm_ss_create(N, P, Q, a, b, c, d, &status) == NULL && status == HM_ERR_NONFINITE,
          "NaN a: status %d", status);
    a[3] = 0;
    d[1] = INFINITY;
    CHECK(hm_ss_create(N, P, Q, a, b, c, d, NULL) == NULL, "inf d, no status_out");
    d[1] = 0.5;
    CHECK(hm_ss_create(SIZE_MAX, P, Q, a, b, c, d, &status) == NULL && status == HM_ERR_DIMENSION,
          "overflowing n_states: status %d", status);

    HmStateSpace *h = hm_ss_create(N, P, Q, a, b, c, d, &status);
    CHECK(h != NULL && status == HM_OK, "create: status %d", status);
    CHECK(hm_ss_step(NULL, &u, y) == HM_ERR_NULL, "step NULL handle");
    CHECK(hm_ss_step(h, NULL, y) == HM_ERR_NULL, "step NULL u");
    CHECK(hm_ss_step(h, &u, NULL) == HM_ERR_NULL, "step NULL y");
    double bad = NAN;
    CHECK(hm_ss_step(h, &bad, y) == HM_ERR_NONFINITE, "step NaN u");
    CHECK(y[0] == 42 && y[1] == 42, "y written on error");
    CHECK(hm_ss_reset(NULL) == HM_ERR_NULL, "reset NULL");
    hm_ss_destroy(h);
    hm_ss_destroy(NULL);

    /* n_states = 0 is a pure gain and needs no A, B, C. */
    h = hm_ss_create(0, P, Q, NULL, NULL, NULL, d, &status);
    CHECK(h != NULL && status == HM_OK, "gain create: status %d", status);
    CHECK(h && hm_ss_step(h, &u, y) == HM_OK && y[0] == 0 && y[1] == 0.5, "gain step");
    hm_ss_destroy(h);
}

/* hm_last_error after the call just made: every failure replaces the message. */
static int last_error_has(const char *part) {
    char msg[512];
    hm_last_error(msg, sizeof msg);
    return strstr(msg, part) != NULL;
}

static void test_every_failure_sets_last_error(void) {
    double a[N * N], b[N * P], c[Q * N], d[Q * P], u = 1.0, y[Q];
    resonator(a, b, c, d);
    int32_t status = -1;

    CHECK(hm_ss_create(N, P, Q, a, NULL, c, d, &status) == NULL && status == HM_ERR_NULL &&
              last_error_has("b (n_states x n_inputs) is NULL but must point to 2 x 1 = 2"),
          "NULL b: status %d", status);
    c[1] = NAN;
    CHECK(hm_ss_create(N, P, Q, a, b, c, d, &status) == NULL && status == HM_ERR_NONFINITE &&
              last_error_has("c[1] (row-major) is not finite"),
          "NaN c: status %d", status);
    c[1] = 0;
    CHECK(hm_ss_create(SIZE_MAX, P, Q, a, b, c, d, &status) == NULL &&
              last_error_has("more than fit in memory"),
          "overflow: status %d", status);

    HmStateSpace *h = hm_ss_create(N, P, Q, a, b, c, d, &status);
    CHECK(h != NULL, "create: status %d", status);
    CHECK(hm_ss_step(NULL, &u, y) == HM_ERR_NULL && last_error_has("state-space handle is NULL"),
          "step NULL handle");
    CHECK(hm_ss_step(h, NULL, y) == HM_ERR_NULL && last_error_has("u is NULL"), "step NULL u");
    CHECK(hm_ss_step(h, &u, NULL) == HM_ERR_NULL && last_error_has("y is NULL"), "step NULL y");
    double bad = -INFINITY;
    CHECK(hm_ss_step(h, &bad, y) == HM_ERR_NONFINITE && last_error_has("u[0] (row-major) is not finite; the state and y are unchanged"),
          "step -inf u");
    CHECK(hm_ss_reset(NULL) == HM_ERR_NULL && last_error_has("state-space handle is NULL"),
          "reset NULL");
    CHECK(hm_ss_destroy(h) == HM_OK, "destroy");
}

/* A destroyed, double-destroyed or foreign handle is refused with HM_ERR_HANDLE (no
 * handle of the same type is created in between, so the memory is not handed out again:
 * the case the header calls detectable). */
static void test_bad_handles(const char *fixtures) {
    double a[N * N], b[N * P], c[Q * N], d[Q * P], u = 1.0, y[Q] = {42, 42};
    resonator(a, b, c, d);
    int32_t status = -1;
    HmStateSpace *h = hm_ss_create(N, P, Q, a, b, c, d, &status);
    CHECK(h != NULL, "create: status %d", status);
    CHECK(hm_ss_destroy(h) == HM_OK, "first destroy");
    CHECK(hm_ss_step(h, &u, y) == HM_ERR_HANDLE && last_error_has("not a live state-space handle"),
          "step after destroy");
    CHECK(y[0] == 42 && y[1] == 42, "y written through a destroyed handle");
    CHECK(hm_ss_reset(h) == HM_ERR_HANDLE, "reset after destroy");
    CHECK(hm_ss_destroy(h) == HM_ERR_HANDLE, "double destroy");
    CHECK(hm_ss_destroy(NULL) == HM_OK, "destroy NULL");

    uint64_t zeros[8] = {0};
    CHECK(hm_ss_step((HmStateSpace *)zeros, &u, y) == HM_ERR_HANDLE, "zeros as a handle");
    CHECK(hm_ss_destroy((HmStateSpace *)zeros) == HM_ERR_HANDLE, "destroy zeros");

    if (fixtures) { /* a controller handle is not a state-space handle */
        char path[4096];
        snprintf(path, sizeof path, "%s/paper.hmc", fixtures);
        HmController *ctl = hm_controller_create_from_file(path, &status);
        CHECK(ctl != NULL, "controller %s: status %d", path, status);
        if (ctl) {
            CHECK(hm_ss_step((HmStateSpace *)ctl, &u, y) == HM_ERR_HANDLE, "foreign step");
            CHECK(hm_ss_destroy((HmStateSpace *)ctl) == HM_ERR_HANDLE, "foreign destroy");
            CHECK(hm_controller_n_act(ctl) == 6, "the controller survived the refusals");
            hm_controller_destroy(ctl);
        }
    }
    CHECK(strcmp(hm_status_message(HM_ERR_HANDLE), "unknown status") != 0, "HM_ERR_HANDLE message");
}

int main(int argc, char **argv) {
    const char *v = hm_version();
    CHECK(v != NULL && strlen(v) > 0, "version");
    test_impulse_response();
    test_errors();
    test_every_failure_sets_last_error();
    test_bad_handles(argc > 1 ? argv[1] : NULL);
    printf("hardmount %s C ABI: %d passed, %d failed\n", v ? v : "?", passed, failed);
    return failed != 0;
}
