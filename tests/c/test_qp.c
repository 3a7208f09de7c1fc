/* C-level tests of cogsym_qp.h (compiled and run by tests/test_qp_c.py).
 *
 * 1. A halfspace projection against its closed form z = z0 - max(0, g'z0 - h) / |g|^2 g.
 * 2. 20,000 seeded random QPs shaped like cogsym's (m rows each owning a slack column
 *    scaled by 1/sqrt(rho), a torque box), solved from the step's feasible start and
 *    checked against the KKT conditions: z - z0 + G' lam = 0, G z <= h, lam >= 0,
 *    lam_i (G z - h)_i = 0, relative to scale = max(1, |z0|, |z|). Every QP must be
 *    SOLVED. The method works with the normal equations G_W G_W' of each intermediate
 *    working set, so its round-off grows with their condition number: these rows are
 *    denser than cogsym's (every row touches every input), and a few intermediate
 *    working sets reach cond ~1e7. The method recomputes z from z0 on its final working
 *    set (the polish), so only that set's conditioning is left in the answer. Measured
 *    (gcc 12, -O2; the program prints these counts): 97.5% meet the KKT conditions to
 *    1e-12, 98.6% to 1e-11, 99.8% to 1e-10, all to 1e-7; all pass cogsym_qp_check at the
 *    step's 1e-9 (relative to max(1, |z0|, |z|)). Required, with margin for other
 *    compilers: 98% to KKT_STRICT, 99.5% passing the check, all to KKT_LOOSE. The rates
 *    are printed.
 * 3. The iteration cap returns COGSYM_QP_MAX_ITER; a duplicated row is solved (a
 *    dependent row is never added: its g'p is 0 along a working-set step, which is why
 *    COGSYM_QP_DEGENERATE is a guard no test can reach); cogsym_qp_check flags a
 *    violated row, a negative multiplier and a non-finite solution.
 * Prints "N passed, M failed" and exits 1 on any failure. */
#include <math.h>
#include <stdio.h>
#include "cogsym_qp.h"

#define NU 3
#define NT 2
#define MR 3
#define NZ (NU + MR)
#define NC (MR + 2 * NT)
/* the KKT tolerances, relative: the method is exact, so what is left is round-off of a few
   dozen operations amplified by the conditioning of G_W G_W' (slack columns of 1/sqrt(rho)
   = 1e-3 next to rows of size ~3 make it up to ~1e7): KKT_EPS is 2^6 machine epsilons */
#define KKT_STRICT 1e-10
#define KKT_LOOSE 1e-7
#define KKT_TOL 1e-9  /* cogsym_qp_check's, as the step uses it */

static unsigned long long rng_state = 20261213ULL;
static double uniform(double lo, double hi) {  /* a 64-bit LCG (Knuth's MMIX constants) */
  rng_state = rng_state * 6364136223846793005ULL + 1442695040888963407ULL;
  return lo + (hi - lo) * (double)(rng_state >> 11) / 9007199254740992.0;
}

static int passed = 0, failed = 0;
static void expect(int ok, const char *what, int index) {
  if (ok) ++passed;
  else { ++failed; fprintf(stderr, "FAILED: %s (case %d)\n", what, index); }
}

static double dwork[COGSYM_QP_DWORK(NZ)];
static int iwork[COGSYM_QP_IWORK(NZ, NC)];

static void halfspace(void) {
  double G[NZ] = {1.0, -2.0, 0.5, 0.0, 0.0, 0.0}, h[1] = {0.25}, z0[NZ] = {1.0, 1.0, 1.0, 0.0, 0.0, 0.0};
  double z[NZ], lam[1], gz0 = 0.0, gg = 0.0, err = 0.0;
  int k, it = 0;
  cogsym_qp_status st;
  /* a feasible start: the point on the plane closest to the origin */
  for (k = 0; k < NZ; ++k) { gz0 += G[k] * z0[k]; gg += G[k] * G[k]; }
  for (k = 0; k < NZ; ++k) z[k] = h[0] / gg * G[k];
  st = cogsym_qp_solve(NZ, 1, G, h, z0, z, lam, 20, &it, dwork, iwork);
  for (k = 0; k < NZ; ++k) err = fmax(err, fabs(z[k] - (z0[k] - fmax(0.0, gz0 - h[0]) / gg * G[k])));
  expect(st == COGSYM_QP_SOLVED && err < 1e-14, "halfspace projection equals its closed form", 0);
  expect(fabs(lam[0] - fmax(0.0, gz0 - h[0]) / gg) < 1e-14, "halfspace multiplier equals its closed form", 0);
}

static void random_qps(int count) {
  static const double rho_sqrt_inv[MR] = {1e-3, 1e-2, 1e-1};
  int c, i, k, active_cases = 0, strict = 0, checked = 0, within_1e12 = 0, within_1e11 = 0;
  for (c = 0; c < count; ++c) {
    double G[NC * NZ], h[NC], z0[NZ], z[NZ], lam[NC], r[NZ], scale = 1.0, tau_max = uniform(0.5, 50.0), worst = 0.0;
    int it = 0, any_active = 0;
    cogsym_qp_status st;
    for (k = 0; k < NC * NZ; ++k) G[k] = 0.0;
    for (i = 0; i < MR; ++i) {
      for (k = 0; k < NU; ++k) G[i * NZ + k] = uniform(-3.0, 3.0);
      G[i * NZ + NU + i] = -rho_sqrt_inv[i];
      h[i] = uniform(-20.0, 20.0);
    }
    for (k = 0; k < NT; ++k) {
      G[(MR + k) * NZ + k] = 1.0; h[MR + k] = tau_max;
      G[(MR + NT + k) * NZ + k] = -1.0; h[MR + NT + k] = tau_max;
    }
    for (k = 0; k < NU; ++k) z0[k] = uniform(-60.0, 60.0);
    for (k = NU; k < NZ; ++k) z0[k] = 0.0;
    /* the step's feasible start: torques into the box, each slack just large enough */
    for (k = 0; k < NU; ++k) z[k] = z0[k];
    for (k = 0; k < NT; ++k) z[k] = fmin(tau_max, fmax(-tau_max, z[k]));
    for (i = 0; i < MR; ++i) {
      double viol = cogsym_qp_dot(G + i * NZ, z, NU) - h[i];
      z[NU + i] = viol > 0.0 ? viol / rho_sqrt_inv[i] : 0.0;
    }
    st = cogsym_qp_solve(NZ, NC, G, h, z0, z, lam, COGSYM_QP_MAXIT(NZ, NC), &it, dwork, iwork);
    if (st != COGSYM_QP_SOLVED) { expect(0, "random QP solved", c); continue; }
    for (k = 0; k < NZ; ++k) scale = fmax(scale, fmax(fabs(z0[k]), fabs(z[k])));
    for (k = 0; k < NZ; ++k) r[k] = z[k] - z0[k];
    for (i = 0; i < NC; ++i) {
      double slack = cogsym_qp_dot(G + i * NZ, z, NZ) - h[i];
      for (k = 0; k < NZ; ++k) r[k] += lam[i] * G[i * NZ + k];
      worst = fmax(worst, fmax(slack, -lam[i]));
      worst = fmax(worst, fabs(lam[i] * slack) / scale);
      any_active |= lam[i] > 0.0;
    }
    for (k = 0; k < NZ; ++k) worst = fmax(worst, fabs(r[k]));
    active_cases += any_active;
    expect(worst <= KKT_LOOSE * scale, "random QP meets the KKT conditions to KKT_LOOSE", c);
    strict += worst <= KKT_STRICT * scale;
    within_1e12 += worst <= 1e-12 * scale;
    within_1e11 += worst <= 1e-11 * scale;
    checked += cogsym_qp_check(NZ, NC, G, h, z0, z, lam, KKT_TOL) == 0;
  }
  printf("random QPs: %d, with active rows %d, KKT to 1e-12: %d, to 1e-11: %d, to 1e-10: %d, "
         "passing the step's check: %d\n", count, active_cases, within_1e12, within_1e11, strict, checked);
  expect(active_cases > count / 2, "most random QPs have active constraints (the test is not trivial)", active_cases);
  expect(strict >= count - count / 50, "at least 98% meet the KKT conditions to KKT_STRICT", strict);
  expect(checked >= count - count / 200, "at least 99.5% pass the step's own check", checked);
}

static void failures(void) {
  double G[2 * NZ] = {0}, h[2] = {-1.0, -1.0}, z0[NZ] = {0}, z[NZ] = {0}, lam[2];
  int it = 0;
  /* two identical rows u_0 <= -1, no slack columns: start feasible at u_0 = -1 */
  G[0] = 1.0; G[NZ] = 1.0; z[0] = -2.0;
  expect(cogsym_qp_solve(NZ, 2, G, h, z0, z, lam, 0, &it, dwork, iwork) == COGSYM_QP_MAX_ITER && it == 0,
         "the iteration cap returns MAX_ITER", 0);
  z[0] = -2.0;
  expect(cogsym_qp_solve(NZ, 2, G, h, z0, z, lam, 50, &it, dwork, iwork) == COGSYM_QP_SOLVED && z[0] == -1.0
         && lam[0] + lam[1] == 1.0, "a duplicated row is solved, one copy carrying the multiplier", 0);
  z[0] = 0.0; lam[0] = lam[1] = 0.0;
  expect(cogsym_qp_check(NZ, 2, G, h, z0, z, lam, KKT_TOL) == 1, "the check flags a violated row", 0);
  z[0] = -1.0; lam[0] = -1.0;
  expect(cogsym_qp_check(NZ, 2, G, h, z0, z, lam, KKT_TOL) == 1, "the check flags a negative multiplier", 0);
  z[0] = NAN; lam[0] = 0.0;
  expect(cogsym_qp_check(NZ, 2, G, h, z0, z, lam, KKT_TOL) == 1, "the check flags a non-finite solution", 0);
}

int main(void) {
  halfspace();
  random_qps(20000);
  failures();
  printf("%d passed, %d failed\n", passed, failed);
  return failed != 0;
}
