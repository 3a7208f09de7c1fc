/* C-level tests of cogsym_qp.h (compiled and run by tests/test_qp_c.py).
 *
 * 1. A halfspace projection against its closed form z = z0 - max(0, g'z0 - h) / |g|^2 g.
 * 2. 20,000 seeded random feasible QPs shaped like cogsym's step (hard rows on the inputs, soft
 *    rows each owning a slack column scaled by 1/sqrt(rho), a torque box, and rows that are
 *    redundant combinations of others), checked against the KKT conditions z - z0 + G' lam = 0,
 *    G z <= h, lam >= 0, lam_i (G z - h)_i = 0, relative to scale = max(1, |z0|, |z|). The
 *    problems are feasible by construction (a random point satisfies every row), so each must
 *    be SOLVED; the rates within 1e-12 and 1e-10 are printed.
 * 3. 5,000 seeded random infeasible QPs: k rows with a positive combination sum_i l_i G_i = 0
 *    and sum_i l_i h_i < 0 (Farkas), hidden among feasible rows and the box; each must be
 *    INFEASIBLE.
 * 4. Failure shapes: the iteration cap returns MAX_ITER; duplicated rows are solved with one
 *    multiplier between them; a zero row with h < 0 is infeasible; cogsym_qp_check flags a
 *    violated row, a negative multiplier and a non-finite solution.
 * Prints "N passed, M failed" and exits 1 on any failure. */
#include <math.h>
#include <stdio.h>
#include "cogsym_qp.h"

#define NU 3
#define NT 2
#define MH 3               /* hard rows */
#define MS 1               /* soft rows, each with a slack column */
#define NZ (NU + MS)
#define NC (MH + MS + 2 + 2 * NT)  /* rows, two redundant combinations, the box */
/* KKT tolerances, relative to scale: the optimum is exact up to round-off of the orthogonal
   factors' updates (a few dozen rotations) and of the final product z0 - G_A' lam_A */
#define KKT_STRICT 1e-10
#define KKT_LOOSE 1e-8
#define KKT_TOL 1e-9  /* cogsym_qp_check's, as the step uses it */

static unsigned long long rng_state = 20261219ULL;
static double uniform(double lo, double hi) {  /* a 64-bit LCG (Knuth's MMIX constants) */
  rng_state = rng_state * 6364136223846793005ULL + 1442695040888963407ULL;
  return lo + (hi - lo) * (double)(rng_state >> 11) / 9007199254740992.0;
}

static int passed = 0, failed = 0;
static void expect(int ok, const char *what, int index) {
  if (ok) ++passed;
  else { ++failed; fprintf(stderr, "FAILED: %s (case %d)\n", what, index); }
}

static double dwork[COGSYM_QP_DWORK(NZ, NC)];
static int iwork[COGSYM_QP_IWORK(NZ, NC)];

static void halfspace(void) {
  double G[NZ] = {1.0, -2.0, 0.5, 0.0}, h[1] = {0.25}, z0[NZ] = {1.0, 1.0, 1.0, 0.0};
  double z[NZ], lam[1], gz0 = 0.0, gg = 0.0, err = 0.0;
  int k, it = 0;
  cogsym_qp_status st;
  for (k = 0; k < NZ; ++k) { gz0 += G[k] * z0[k]; gg += G[k] * G[k]; }
  st = cogsym_qp_solve(NZ, 1, G, h, z0, z, lam, 20, &it, dwork, iwork);
  for (k = 0; k < NZ; ++k) err = fmax(err, fabs(z[k] - (z0[k] - fmax(0.0, gz0 - h[0]) / gg * G[k])));
  expect(st == COGSYM_QP_SOLVED && err < 1e-14, "halfspace projection equals its closed form", 0);
  expect(fabs(lam[0] - fmax(0.0, gz0 - h[0]) / gg) < 1e-14, "halfspace multiplier equals its closed form", 0);
}

/* cogsym-shaped rows: hard rows on u, soft rows with a slack column, two redundant rows, the box.
   With feasible_at (a point of the inputs), every row's h is set so that the point satisfies it. */
static void random_rows(double *G, double *h, double *tau_max, const double *feasible_at) {
  static const double rho_sqrt_inv[MS] = {1e-1};
  int i, k;
  *tau_max = uniform(5.0, 50.0);
  for (k = 0; k < NC * NZ; ++k) G[k] = 0.0;
  for (i = 0; i < MH + MS; ++i) {
    double gu = 0.0;
    for (k = 0; k < NU; ++k) { G[i * NZ + k] = uniform(-3.0, 3.0); gu += G[i * NZ + k] * feasible_at[k]; }
    if (i >= MH) G[i * NZ + NU + i - MH] = -rho_sqrt_inv[i - MH];
    h[i] = gu + uniform(0.0, 20.0);
  }
  for (i = 0; i < 2; ++i) {  /* a positive combination of two hard rows, with room to spare */
    double a = uniform(0.1, 2.0), b = uniform(0.1, 2.0);
    int r = MH + MS + i;
    for (k = 0; k < NZ; ++k) G[r * NZ + k] = a * G[i * NZ + k] + b * G[(i + 1) * NZ + k];
    h[r] = a * h[i] + b * h[i + 1] + uniform(0.0, 1.0) * (i == 0);
  }
  for (k = 0; k < NT; ++k) {
    int r = MH + MS + 2 + 2 * k;
    G[r * NZ + k] = 1.0; h[r] = *tau_max;
    G[(r + 1) * NZ + k] = -1.0; h[r + 1] = *tau_max;
  }
}

static void random_feasible(int count) {
  int c, i, k, active_cases = 0, strict = 0, within_1e12 = 0, checked = 0;
  for (c = 0; c < count; ++c) {
    double G[NC * NZ], h[NC], z0[NZ], z[NZ], lam[NC], res[NZ], point[NU], tau_max, scale = 1.0, worst = 0.0;
    int it = 0, any_active = 0;
    cogsym_qp_status st;
    for (k = 0; k < NU; ++k) point[k] = uniform(-4.0, 4.0);
    random_rows(G, h, &tau_max, point);
    for (k = 0; k < NU; ++k) z0[k] = uniform(-60.0, 60.0);
    for (k = NU; k < NZ; ++k) z0[k] = 0.0;
    st = cogsym_qp_solve(NZ, NC, G, h, z0, z, lam, COGSYM_QP_MAXIT(NZ, NC), &it, dwork, iwork);
    if (st != COGSYM_QP_SOLVED) { expect(0, "a feasible random QP is solved", c); continue; }
    for (k = 0; k < NZ; ++k) scale = fmax(scale, fmax(fabs(z0[k]), fabs(z[k])));
    for (k = 0; k < NZ; ++k) res[k] = z[k] - z0[k];
    for (i = 0; i < NC; ++i) {
      double slack = cogsym_qp_dot(G + i * NZ, z, NZ) - h[i];
      for (k = 0; k < NZ; ++k) res[k] += lam[i] * G[i * NZ + k];
      worst = fmax(worst, fmax(slack, -lam[i]) / scale);
      worst = fmax(worst, fabs(lam[i] * slack) / (scale * scale));
      any_active |= lam[i] > 0.0;
    }
    for (k = 0; k < NZ; ++k) worst = fmax(worst, fabs(res[k]) / scale);
    active_cases += any_active;
    expect(worst <= KKT_LOOSE, "a feasible random QP meets the KKT conditions to KKT_LOOSE", c);
    strict += worst <= KKT_STRICT;
    within_1e12 += worst <= 1e-12;
    checked += cogsym_qp_check(NZ, NC, G, h, z0, z, lam, KKT_TOL) == 0;
  }
  printf("feasible random QPs: %d, with active rows %d, KKT to 1e-12: %d, to 1e-10: %d, passing the step's "
         "check: %d\n", count, active_cases, within_1e12, strict, checked);
  expect(active_cases > count / 2, "most random QPs have active constraints (the test is not trivial)", active_cases);
  expect(strict >= count - count / 100, "at least 99% meet the KKT conditions to KKT_STRICT", strict);
  expect(checked == count, "every solution passes the step's own check", checked);
}

static void random_infeasible(int count) {
  int c, i, k, found = 0;
  for (c = 0; c < count; ++c) {
    double G[NC * NZ], h[NC], z0[NZ], z[NZ], lam[NC], point[NU], tau_max, l[3], comb = 0.0;
    int it = 0, rows[3] = {0, 1, 2};
    for (k = 0; k < NU; ++k) point[k] = uniform(-4.0, 4.0);
    random_rows(G, h, &tau_max, point);
    /* rows 0 and 1 stay; row 2 becomes -(l0 G0 + l1 G1) / l2 with h2 below -(l0 h0 + l1 h1) / l2 */
    for (i = 0; i < 3; ++i) l[i] = uniform(0.2, 3.0);
    for (k = 0; k < NZ; ++k) G[rows[2] * NZ + k] = -(l[0] * G[rows[0] * NZ + k] + l[1] * G[rows[1] * NZ + k]) / l[2];
    for (i = 0; i < 2; ++i) comb += l[i] * h[rows[i]];
    h[rows[2]] = -comb / l[2] - uniform(1e-3, 5.0);
    for (i = MH + MS; i < MH + MS + 2; ++i) h[i] = 1e6;  /* the redundant rows no longer are: make them inert */
    for (k = 0; k < NU; ++k) z0[k] = uniform(-60.0, 60.0);
    for (k = NU; k < NZ; ++k) z0[k] = 0.0;
    found += cogsym_qp_solve(NZ, NC, G, h, z0, z, lam, COGSYM_QP_MAXIT(NZ, NC), &it, dwork, iwork)
             == COGSYM_QP_INFEASIBLE;
  }
  printf("infeasible random QPs: %d, found infeasible: %d\n", count, found);
  expect(found == count, "every infeasible random QP is found infeasible", found);
}

static void failures(void) {
  double G[2 * NZ] = {0}, h[2] = {-1.0, -1.0}, z0[NZ] = {0}, z[NZ] = {0}, lam[2];
  int it = 0;
  /* two identical rows u_0 <= -1 */
  G[0] = 1.0; G[NZ] = 1.0;
  expect(cogsym_qp_solve(NZ, 2, G, h, z0, z, lam, 0, &it, dwork, iwork) == COGSYM_QP_MAX_ITER,
         "the iteration cap returns MAX_ITER", 0);
  expect(cogsym_qp_solve(NZ, 2, G, h, z0, z, lam, 50, &it, dwork, iwork) == COGSYM_QP_SOLVED && z[0] == -1.0
         && lam[0] + lam[1] == 1.0, "a duplicated row is solved, one copy carrying the multiplier", 0);
  G[0] = 0.0; G[NZ] = 0.0;
  expect(cogsym_qp_solve(NZ, 2, G, h, z0, z, lam, 50, &it, dwork, iwork) == COGSYM_QP_INFEASIBLE,
         "a zero row with h < 0 is infeasible", 0);
  G[0] = 1.0; G[NZ] = 1.0;
  z[0] = 0.0; lam[0] = lam[1] = 0.0;
  expect(cogsym_qp_check(NZ, 2, G, h, z0, z, lam, KKT_TOL) == 1, "the check flags a violated row", 0);
  z[0] = -1.0; lam[0] = -1.0;
  expect(cogsym_qp_check(NZ, 2, G, h, z0, z, lam, KKT_TOL) == 1, "the check flags a negative multiplier", 0);
  z[0] = NAN; lam[0] = 0.0;
  expect(cogsym_qp_check(NZ, 2, G, h, z0, z, lam, KKT_TOL) == 1, "the check flags a non-finite solution", 0);
}

int main(void) {
  halfspace();
  random_feasible(20000);
  random_infeasible(5000);
  failures();
  printf("%d passed, %d failed\n", passed, failed);
  return failed != 0;
}
