/* cogsym_ocp_qp.h: the stage-wise QP of an MPC's real-time iteration, as plain C99 (header only).
 *
 *   minimise   sum_k 1/2 z_k' H_k z_k + g_k' z_k  +  1/2 x_N' H_N x_N + g_N' x_N,   z_k = [x_k; u_k]
 *   subject to x_0 = x0,   x_k+1 = A_k x_k + B_k u_k + c_k,          k = 0 .. N-1
 *              dlo_k <= D_k z_k <= dup_k,  zlo_k <= z_k <= zup_k,     x_N: zlo_N <= x_N <= zup_N
 *
 * (nx states, nu inputs, nc general rows per stage; a bound of +-HUGE_VAL is no bound; the bounds
 * of x_0 are not used, x_0 is x0). Every matrix is dense and column-major, one block per stage
 * after the other: H (N blocks nz x nz, nz = nx + nu, then nx x nx), A (nx x nx), B (nx x nu),
 * D (nc x nz); CasADi's dense outputs have this layout.
 *
 * Method: Mehrotra's primal-dual interior point (predictor-corrector), with every finite bound an
 * inequality G_j z + s_j = h_j, s_j >= 0, with its multiplier lam_j >= 0. Its Newton system, with
 * W = diag(lam / s), is the equality-constrained QP
 *
 *   minimise 1/2 dz' (H + G' W G) dz + qt' dz   s.t. the dynamics linearised (their residual e_k),
 *   qt = H z + g + G' lam + G' S^-1 (Lam r_p - r_c),   r_p = G z + s - h,   r_c = s lam (- sigma mu),
 *
 * solved stage by stage by the Riccati recursion (backward from P_N = Ht_N):
 *
 *   Rbar = R + B' P B,  Sbar = S + B' P A,  K = -Rbar^-1 Sbar,  P_k = Q + A' P A + Sbar' K,
 *   v = P e + p,  kff = -Rbar^-1 (r + B' v),  p_k = q + A' v + K' (r + B' v),
 *   forward: dx_0 = 0,  du_k = K dx_k + kff,  dx_k+1 = A dx_k + B du_k + e_k,  pi_k+1 = P dx_k+1 + p,
 *
 * (Q, S, R the blocks of H + G' W G, q, r those of qt, P = P_k+1), O(N (nx + nu)^3) per solve and
 * no matrix larger than a stage's. The factorisation (P, K, Rbar's Cholesky factor) is computed once
 * per iteration and used by its two solves (predictor and corrector). pi_k is the multiplier of
 * x_k = A x_k-1 + B u_k-1 + c (the Lagrangian's term pi_k' (A x + B u + c - x_k)).
 *
 * It stops when the residuals of stationarity, of the dynamics and of the inequalities are each
 * <= tol (absolute) and the complementarity s' lam / m <= tol; otherwise it reports:
 *   COGSYM_OCP_QP_INFEASIBLE  a lower bound above its upper one (before any iteration: proved), or
 *                             a multiplier beyond COGSYM_OCP_QP_BIG (diverging multipliers, whose
 *                             scaled (lam, pi) approach a Farkas certificate; not checked as one);
 *   COGSYM_OCP_QP_UNBOUNDED   a diagonal entry of Rbar in [-1e-12, 1e-12] (no curvature along an input
 *                             the constraints leave free: not strictly convex there) or |z| exceeded BIG;
 *   COGSYM_OCP_QP_NUMERICAL   a residual or an iterate that is not finite (from data that is not),
 *                             an indefinite Rbar (a cost that is not convex, or the recursion's round-off),
 *                             or steps of length < 1e-12 for 5 iterations;
 *   COGSYM_OCP_QP_MAX_ITER    max_iter iterations without convergence.
 * It never loops beyond max_iter. With warm set, z on entry is the start (its x_0 replaced by x0),
 * else the start is z = 0 with x_0 = x0; s = max(h - G z, 1), lam = 1 in both cases. Two guards
 * keep the last iterations well conditioned: the centring target sigma mu stays >= tol / 10, and a
 * Cholesky pivot of Rbar that cancellation took below 1e-13 of its diagonal is raised to that.
 *
 * Memory: none is allocated; the caller passes COGSYM_OCP_QP_WORK(N, nx, nu, nc) doubles and
 * COGSYM_OCP_QP_IWORK(N, nx, nu, nc) ints.
 * cogsym's own C; tested against clarabel on random stage-wise QPs (tests/test_ocp_qp.py).
 */
#ifndef COGSYM_OCP_QP_H
#define COGSYM_OCP_QP_H

#include <math.h>
#include <stddef.h>
#include <string.h>

#define COGSYM_OCP_QP_SOLVED 0
#define COGSYM_OCP_QP_MAX_ITER 1
#define COGSYM_OCP_QP_INFEASIBLE 2
#define COGSYM_OCP_QP_UNBOUNDED 3
#define COGSYM_OCP_QP_NUMERICAL 4

/* a multiplier or an iterate beyond this is a certificate of infeasibility / unboundedness */
#define COGSYM_OCP_QP_BIG 1e12

typedef struct {
  int N, nx, nu, nc;
  const double *H, *g, *A, *B, *c, *D, *dlo, *dup, *zlo, *zup, *x0;
} cogsym_ocp_qp;

/* the inequalities' layout of lam: per stage k < N, [z lower (nz), z upper (nz), row lower (nc),
   row upper (nc)]; then the terminal [x lower (nx), x upper (nx)] */
#define COGSYM_OCP_QP_NI(N, nx, nu, nc) ((N) * (2 * ((nx) + (nu)) + 2 * (nc)) + 2 * (nx))
#define COGSYM_OCP_QP_NZ(N, nx, nu) ((N) * ((nx) + (nu)) + (nx))
/* the blocks of one real-time iteration (cogsym_ocp_qp.c's cogsym_rti_step, m rows per stage): the stage
   data c, A, B, S, D, the gradient, the rows' and the variables' bounds, x_0 and the multipliers pi */
#define COGSYM_RTI_BLOCKS(N, nx, nu, m)                                                                \
  ((N) * (nx) + (N) * (nx) * (nx) + (N) * (nx) * (nu) + (N) * (m) + (N) * (m) * ((nx) + (nu)) +         \
   3 * COGSYM_OCP_QP_NZ(N, nx, nu) + 2 * (N) * (m) + (nx) + (N) * (nx))
#define COGSYM_OCP_QP_WORK(N, nx, nu, nc)                                                          \
  ((N) * ((nx) + (nu)) * ((nx) + (nu)) + (nx) * (nx) + 3 * COGSYM_OCP_QP_NZ(N, nx, nu) +            \
   ((N) + 1) * ((nx) * (nx) + (nx)) + (N) * ((nu) * (nu) + (nu) * (nx) + 2 * (nu) + 2 * (nx)) +     \
   (N) * ((nx) + (nu)) * (nc) + 2 * (nx) * ((nx) + (nu)) + (nx) + (nu) +                            \
   7 * COGSYM_OCP_QP_NI(N, nx, nu, nc))
#define COGSYM_OCP_QP_IWORK(N, nx, nu, nc) (3 * COGSYM_OCP_QP_NI(N, nx, nu, nc))

/* The inequalities that exist (a finite bound; not x_0's), a = 0 .. m - 1, each G_a z_k + s_a = h_a:
   stage[a], index[a] (an entry of z_k, or a row of D_k) and kind[a] (-1 / +1: z_k's lower / upper
   bound, -2 / +2: D_k's), h[a], and pos[a] its place in lam's layout. */
typedef struct {
  double *Ht, *qt, *rd0, *dz, *P, *p, *L, *Ldinv, *K, *kff, *pin, *re, *DT, *PM, *MT, *v, *rbar;
  double *h, *s, *lam, *ds, *dlam, *rp, *rc;
  int *stage, *index, *kind;
  int m;
} cogsym_ocp_qp_ws;

static void cogsym_ocp_qp_carve(const cogsym_ocp_qp *qp, double *w, int *iw, cogsym_ocp_qp_ws *ws) {
  int N = qp->N, nx = qp->nx, nu = qp->nu, nz = nx + nu;
  int nzt = COGSYM_OCP_QP_NZ(N, nx, nu), ni = COGSYM_OCP_QP_NI(N, nx, nu, qp->nc);
  ws->Ht = w; w += N * nz * nz + nx * nx;
  ws->qt = w; w += nzt;
  ws->rd0 = w; w += nzt;
  ws->dz = w; w += nzt;
  ws->P = w; w += (N + 1) * nx * nx;
  ws->p = w; w += (N + 1) * nx;
  ws->L = w; w += N * nu * nu;
  ws->Ldinv = w; w += N * nu;
  ws->K = w; w += N * nu * nx;
  ws->kff = w; w += N * nu;
  ws->pin = w; w += N * nx;
  ws->re = w; w += N * nx;
  ws->DT = w; w += N * nz * qp->nc;
  ws->PM = w; w += nx * nz;
  ws->MT = w; w += nz * nx;
  ws->v = w; w += nx;
  ws->rbar = w; w += nu;
  ws->h = w; w += ni;
  ws->s = w; w += ni;
  ws->lam = w; w += ni;
  ws->ds = w; w += ni;
  ws->dlam = w; w += ni;
  ws->rp = w; w += ni;
  ws->rc = w;
  ws->stage = iw; iw += ni;
  ws->index = iw; iw += ni;
  ws->kind = iw;
}

/* the inequalities that exist, D's rows transposed (DT_k: nz x nc, column r = row r of D_k), and
   whether some lower bound lies above its upper one (0: it does) */
static int cogsym_ocp_qp_setup(const cogsym_ocp_qp *qp, cogsym_ocp_qp_ws *ws) {
  int N = qp->N, nx = qp->nx, nz = nx + qp->nu, nc = qp->nc, k, i, r, m = 0, ok = 1;
  for (k = 0; k < N; ++k)
    for (r = 0; r < nc; ++r)
      for (i = 0; i < nz; ++i) ws->DT[(size_t)k * nz * nc + i + (size_t)r * nz] = qp->D[(size_t)k * nc * nz + r + (size_t)i * nc];
  for (k = 0; k <= N; ++k) {
    int n = k < N ? nz : nx;
    size_t off = (size_t)k * nz;
    for (i = k == 0 ? nx : 0; i < n; ++i) {
      double lo = qp->zlo[off + i], hi = qp->zup[off + i];
      if (lo > hi) ok = 0;
      if (isfinite(lo)) { ws->stage[m] = k; ws->index[m] = i; ws->kind[m] = -1; ws->h[m++] = -lo; }
      if (isfinite(hi)) { ws->stage[m] = k; ws->index[m] = i; ws->kind[m] = 1; ws->h[m++] = hi; }
    }
    if (k < N)
      for (r = 0; r < nc; ++r) {
        double lo = qp->dlo[(size_t)k * nc + r], hi = qp->dup[(size_t)k * nc + r];
        if (lo > hi) ok = 0;
        if (isfinite(lo)) { ws->stage[m] = k; ws->index[m] = r; ws->kind[m] = -2; ws->h[m++] = -lo; }
        if (isfinite(hi)) { ws->stage[m] = k; ws->index[m] = r; ws->kind[m] = 2; ws->h[m++] = hi; }
      }
  }
  ws->m = m;
  return ok;
}

/* lam's place in the layout of COGSYM_OCP_QP_NI for inequality a */
static int cogsym_ocp_qp_pos(const cogsym_ocp_qp *qp, const cogsym_ocp_qp_ws *ws, int a) {
  int nz = qp->nx + qp->nu, k = ws->stage[a], kind = ws->kind[a];
  int base = k * (2 * nz + 2 * qp->nc);
  if (kind == -1) return base + ws->index[a];
  if (kind == 1) return base + (k < qp->N ? nz : qp->nx) + ws->index[a];
  return base + 2 * nz + (kind == 2 ? qp->nc : 0) + ws->index[a];
}

/* G_a z */
static double cogsym_ocp_qp_Gz(const cogsym_ocp_qp *qp, const cogsym_ocp_qp_ws *ws, int a, const double *z) {
  int nz = qp->nx + qp->nu, k = ws->stage[a], kind = ws->kind[a], i;
  const double *zk = z + (size_t)k * nz, *d;
  double v = 0.0;
  if (kind == -1 || kind == 1) return kind * zk[ws->index[a]];
  d = ws->DT + (size_t)k * nz * qp->nc + (size_t)ws->index[a] * nz;
  for (i = 0; i < nz; ++i) v += d[i] * zk[i];
  return kind > 0 ? v : -v;
}

/* out += G_a' t */
static void cogsym_ocp_qp_GTa(const cogsym_ocp_qp *qp, const cogsym_ocp_qp_ws *ws, int a, double t, double *out) {
  int nz = qp->nx + qp->nu, k = ws->stage[a], kind = ws->kind[a], i;
  double *ok = out + (size_t)k * nz;
  const double *d;
  if (kind == -1 || kind == 1) { ok[ws->index[a]] += kind * t; return; }
  d = ws->DT + (size_t)k * nz * qp->nc + (size_t)ws->index[a] * nz;
  if (kind < 0) t = -t;
  for (i = 0; i < nz; ++i) ok[i] += t * d[i];
}

/* max(r, x) that keeps a NaN (fmax drops it): a residual or an iterate that is not a number stays
   one, so that the solver reports it instead of converging on the other entries */
static double cogsym_ocp_qp_max(double r, double x) { return (x > r || x != x) ? x : r; }

/* lower Cholesky factor of the n x n column-major a (in place). 0 if a diagonal entry is <= 1e-12 (or
   not a number): no curvature along that input, the cost not strictly convex there. A pivot that
   cancellation has brought below 1e-13 of its diagonal (the lam / s of nearly active bounds reach
   1e12 and more near the optimum) is raised to that: the Newton step of a slightly regularised
   system, which the next iteration corrects. -1 if the matrix is indefinite beyond round-off (a
   diagonal entry < -1e-12, or a pivot below -1e-8 of its diagonal: a cost that is not convex, or a
   recursion whose P lost its definiteness) or not a number. */
static int cogsym_ocp_qp_chol(double *a, int n) {
  int i, j, l;
  for (j = 0; j < n; ++j) {
    double d = a[j + j * n], diag = d;
    if (diag != diag || diag < -1e-12) return -1;
    if (!(diag > 1e-12)) return 0;
    for (l = 0; l < j; ++l) d -= a[j + l * n] * a[j + l * n];
    if (!(d > -1e-8 * diag)) return -1;
    if (!(d > 1e-13 * diag)) d = 1e-13 * diag;
    d = sqrt(d);
    a[j + j * n] = d;
    for (i = j + 1; i < n; ++i) {
      double t = a[i + j * n];
      for (l = 0; l < j; ++l) t -= a[i + l * n] * a[j + l * n];
      a[i + j * n] = t / d;
    }
    for (i = 0; i < j; ++i) a[i + j * n] = 0.0;
  }
  return 1;
}

/* x <- (L L')^-1 x, with dinv[i] = 1 / L_ii */
static void cogsym_ocp_qp_cholsolve(const double *L, const double *dinv, int n, double *x) {
  int i, l;
  for (i = 0; i < n; ++i) {
    for (l = 0; l < i; ++l) x[i] -= L[i + l * n] * x[l];
    x[i] *= dinv[i];
  }
  for (i = n - 1; i >= 0; --i) {
    for (l = i + 1; l < n; ++l) x[i] -= L[l + i * n] * x[l];
    x[i] *= dinv[i];
  }
}

/* C += A B (column-major: A m x kk with leading dimension lda, B kk x n, C m x n), column by column
   as sums of A's columns (contiguous inner loops; B's zeros, such as the dynamics' decoupled
   blocks, skipped). lower: only C's entries on and below the diagonal (C square, the product
   symmetric) */
static void cogsym_ocp_qp_gemm_part(int m, int n, int kk, const double *restrict A, int lda, const double *restrict B,
                                    int ldb, double *restrict C, int ldc, int lower) {
  int i, j, l;
  /* four columns of C at a time (each column of A loaded once for the four), then the rest */
  for (j = 0; j + 4 <= n; j += 4) {
    double *c0 = C + (size_t)j * ldc, *c1 = c0 + ldc, *c2 = c1 + ldc, *c3 = c2 + ldc;
    const double *b0 = B + (size_t)j * ldb, *b1 = b0 + ldb, *b2 = b1 + ldb, *b3 = b2 + ldb;
    int i0 = lower ? j : 0;
    for (l = 0; l < kk; ++l) {
      const double *a = A + (size_t)l * lda, x0 = b0[l], x1 = b1[l], x2 = b2[l], x3 = b3[l];
      if (x0 == 0.0 && x1 == 0.0 && x2 == 0.0 && x3 == 0.0) continue;
      if (lower) {  /* rows j .. j+2 of the first columns lie above the diagonal of the later ones */
        c0[j] += a[j] * x0;
        c0[j + 1] += a[j + 1] * x0; c1[j + 1] += a[j + 1] * x1;
        c0[j + 2] += a[j + 2] * x0; c1[j + 2] += a[j + 2] * x1; c2[j + 2] += a[j + 2] * x2;
        i0 = j + 3;
      }
      for (i = i0; i < m; ++i) {
        const double ai = a[i];
        c0[i] += ai * x0;
        c1[i] += ai * x1;
        c2[i] += ai * x2;
        c3[i] += ai * x3;
      }
    }
  }
  for (; j < n; ++j) {
    double *c = C + (size_t)j * ldc;
    int i0 = lower ? j : 0;
    for (l = 0; l < kk; ++l) {
      const double b = B[l + (size_t)j * ldb], *a = A + (size_t)l * lda;
      if (b == 0.0) continue;
      for (i = i0; i < m; ++i) c[i] += a[i] * b;
    }
  }
}

static void cogsym_ocp_qp_gemm(int m, int n, int kk, const double *A, int lda, const double *B, int ldb, double *C,
                               int ldc) {
  cogsym_ocp_qp_gemm_part(m, n, kk, A, lda, B, ldb, C, ldc, 0);
}

/* the modified Hessian Ht = H + G' W G and the Riccati factorisation: 1, or the Cholesky
   factorisation's failure (0: no curvature, -1: round-off) */
static int cogsym_ocp_qp_factor(const cogsym_ocp_qp *qp, cogsym_ocp_qp_ws *ws) {
  int N = qp->N, nx = qp->nx, nu = qp->nu, nz = nx + nu, k, i, j, a;
  memcpy(ws->Ht, qp->H, sizeof(double) * ((size_t)N * nz * nz + (size_t)nx * nx));
  for (a = 0; a < ws->m; ++a) {
    int kind = ws->kind[a];
    double w = ws->lam[a] / ws->s[a];
    k = ws->stage[a];
    if (kind == -1 || kind == 1) {
      int n = k < N ? nz : nx, e = ws->index[a];
      ws->Ht[(size_t)k * nz * nz + e + (size_t)e * n] += w;
    } else {
      const double *d = ws->DT + (size_t)k * nz * qp->nc + (size_t)ws->index[a] * nz;
      double *Hk = ws->Ht + (size_t)k * nz * nz;
      for (j = 0; j < nz; ++j) {  /* the lower triangle: the factorisation reads no other */
        double t = w * d[j];
        if (t == 0.0) continue;
        for (i = j; i < nz; ++i) Hk[i + j * nz] += t * d[i];
      }
    }
  }
  memcpy(ws->P + (size_t)N * nx * nx, ws->Ht + (size_t)N * nz * nz, sizeof(double) * nx * nx);
  for (k = N - 1; k >= 0; --k) {
    const double *Ak = qp->A + (size_t)k * nx * nx, *Bk = qp->B + (size_t)k * nx * nu;
    const double *P1 = ws->P + (size_t)(k + 1) * nx * nx;
    double *Hk = ws->Ht + (size_t)k * nz * nz;
    double *Lk = ws->L + (size_t)k * nu * nu, *Kk = ws->K + (size_t)k * nu * nx, *Pk = ws->P + (size_t)k * nx * nx;
    /* Hbar = Ht_k + M' P M, M = [A B]: its blocks are Qbar, Sbar (rows nx.., columns ..nx), Sbar'
       and Rbar. PM = P M, MT = M' */
    memset(ws->PM, 0, sizeof(double) * (size_t)nx * nz);
    cogsym_ocp_qp_gemm(nx, nx, nx, P1, nx, Ak, nx, ws->PM, nx);
    cogsym_ocp_qp_gemm(nx, nu, nx, P1, nx, Bk, nx, ws->PM + nx * nx, nx);
    for (j = 0; j < nx; ++j)
      for (i = 0; i < nx; ++i) ws->MT[j + i * nz] = Ak[i + j * nx];
    for (j = 0; j < nu; ++j)
      for (i = 0; i < nx; ++i) ws->MT[(nx + j) + i * nz] = Bk[i + j * nx];
    cogsym_ocp_qp_gemm_part(nz, nz, nx, ws->MT, nz, ws->PM, nx, Hk, nz, 1);
    for (j = 0; j < nu; ++j)
      for (i = j; i < nu; ++i) Lk[i + j * nu] = Hk[(nx + i) + (nx + j) * nz];
    if ((i = cogsym_ocp_qp_chol(Lk, nu)) != 1) return i;
    for (i = 0; i < nu; ++i) ws->Ldinv[(size_t)k * nu + i] = 1.0 / Lk[i + i * nu];
    /* K = -Rbar^-1 Sbar */
    for (j = 0; j < nx; ++j) {
      double *col = Kk + j * nu;
      for (i = 0; i < nu; ++i) col[i] = -Hk[(nx + i) + j * nz];
      cogsym_ocp_qp_cholsolve(Lk, ws->Ldinv + (size_t)k * nu, nu, col);
    }
    if (k > 0) {
      /* P_k = Qbar + Sbar' K (symmetric: the lower triangle, then mirrored) */
      for (j = 0; j < nx; ++j)
        for (i = j; i < nx; ++i) {
          double t = Hk[i + j * nz];
          const double *si = Hk + nx + (size_t)i * nz, *kj = Kk + (size_t)j * nu;
          int a;
          for (a = 0; a < nu; ++a) t += si[a] * kj[a];
          Pk[i + j * nx] = Pk[j + i * nx] = t;
        }
    }
  }
  return 1;
}

/* one Newton solve for the linear terms qt and the dynamics' residuals re: dz and pin */
static void cogsym_ocp_qp_solve_kkt(const cogsym_ocp_qp *qp, cogsym_ocp_qp_ws *ws) {
  int N = qp->N, nx = qp->nx, nu = qp->nu, nz = nx + nu, k, i, l;
  memcpy(ws->p + (size_t)N * nx, ws->qt + (size_t)N * nz, sizeof(double) * nx);
  for (k = N - 1; k >= 0; --k) {
    const double *Ak = qp->A + (size_t)k * nx * nx, *Bk = qp->B + (size_t)k * nx * nu;
    const double *P1 = ws->P + (size_t)(k + 1) * nx * nx, *p1 = ws->p + (size_t)(k + 1) * nx;
    const double *ek = ws->re + (size_t)k * nx, *qk = ws->qt + (size_t)k * nz;
    const double *Kk = ws->K + (size_t)k * nu * nx;
    double *kff = ws->kff + (size_t)k * nu, *pk = ws->p + (size_t)k * nx;
    memcpy(ws->v, p1, sizeof(double) * nx);
    cogsym_ocp_qp_gemm(nx, 1, nx, P1, nx, ek, nx, ws->v, nx);
    for (i = 0; i < nu; ++i) {
      double t = qk[nx + i];
      for (l = 0; l < nx; ++l) t += Bk[l + i * nx] * ws->v[l];
      ws->rbar[i] = t;
      kff[i] = -t;
    }
    cogsym_ocp_qp_cholsolve(ws->L + (size_t)k * nu * nu, ws->Ldinv + (size_t)k * nu, nu, kff);
    if (k > 0)
      for (i = 0; i < nx; ++i) {
        double t = qk[i];
        for (l = 0; l < nx; ++l) t += Ak[l + i * nx] * ws->v[l];
        for (l = 0; l < nu; ++l) t += Kk[l + i * nu] * ws->rbar[l];
        pk[i] = t;
      }
  }
  memset(ws->dz, 0, sizeof(double) * nx);
  for (k = 0; k < N; ++k) {
    const double *Ak = qp->A + (size_t)k * nx * nx, *Bk = qp->B + (size_t)k * nx * nu;
    const double *Kk = ws->K + (size_t)k * nu * nx;
    const double *P1 = ws->P + (size_t)(k + 1) * nx * nx, *p1 = ws->p + (size_t)(k + 1) * nx;
    double *dx = ws->dz + (size_t)k * nz, *du = dx + nx, *dxn = dx + nz, *pin = ws->pin + (size_t)k * nx;
    memcpy(du, ws->kff + (size_t)k * nu, sizeof(double) * nu);
    cogsym_ocp_qp_gemm(nu, 1, nx, Kk, nu, dx, nx, du, nu);
    memcpy(dxn, ws->re + (size_t)k * nx, sizeof(double) * nx);
    cogsym_ocp_qp_gemm(nx, 1, nx, Ak, nx, dx, nx, dxn, nx);
    cogsym_ocp_qp_gemm(nx, 1, nu, Bk, nx, du, nu, dxn, nx);
    memcpy(pin, p1, sizeof(double) * nx);
    cogsym_ocp_qp_gemm(nx, 1, nx, P1, nx, dxn, nx, pin, nx);
  }
}

/* qt = rd0 + sum_a G_a' (lam_a rp_a - rc_a) / s_a, then the Newton step, then ds and dlam */
static void cogsym_ocp_qp_direction(const cogsym_ocp_qp *qp, cogsym_ocp_qp_ws *ws) {
  int a;
  memcpy(ws->qt, ws->rd0, sizeof(double) * COGSYM_OCP_QP_NZ(qp->N, qp->nx, qp->nu));
  for (a = 0; a < ws->m; ++a) cogsym_ocp_qp_GTa(qp, ws, a, (ws->lam[a] * ws->rp[a] - ws->rc[a]) / ws->s[a], ws->qt);
  cogsym_ocp_qp_solve_kkt(qp, ws);
  for (a = 0; a < ws->m; ++a) {
    ws->ds[a] = -ws->rp[a] - cogsym_ocp_qp_Gz(qp, ws, a, ws->dz);
    ws->dlam[a] = (-ws->rc[a] - ws->lam[a] * ws->ds[a]) / ws->s[a];
  }
}

/* the largest step in (0, 1] keeping s and lam >= 0 */
static double cogsym_ocp_qp_max_step(const cogsym_ocp_qp_ws *ws) {
  double t = 1.0;
  int a;
  for (a = 0; a < ws->m; ++a) {
    if (ws->ds[a] < 0.0) t = fmin(t, -ws->s[a] / ws->ds[a]);
    if (ws->dlam[a] < 0.0) t = fmin(t, -ws->lam[a] / ws->dlam[a]);
  }
  return t;
}

/* the residuals at (z, s, lam, pi): rd0 = H z + g + G' lam, re, rp; returns their largest entries
   (stationarity with pi, dynamics, inequalities) and the complementarity mu */
static void cogsym_ocp_qp_residuals(const cogsym_ocp_qp *qp, cogsym_ocp_qp_ws *ws, const double *z, const double *pi,
                                    double *res) {
  int N = qp->N, nx = qp->nx, nu = qp->nu, nz = nx + nu, k, i, a;
  double rd = 0.0, re = 0.0, rp = 0.0, comp = 0.0;
  memcpy(ws->rd0, qp->g, sizeof(double) * COGSYM_OCP_QP_NZ(N, nx, nu));
  for (k = 0; k <= N; ++k) {
    int n = k < N ? nz : nx;
    cogsym_ocp_qp_gemm(n, 1, n, qp->H + (size_t)k * nz * nz, n, z + (size_t)k * nz, n, ws->rd0 + (size_t)k * nz, n);
  }
  for (a = 0; a < ws->m; ++a) {
    cogsym_ocp_qp_GTa(qp, ws, a, ws->lam[a], ws->rd0);
    ws->rp[a] = cogsym_ocp_qp_Gz(qp, ws, a, z) + ws->s[a] - ws->h[a];
    rp = cogsym_ocp_qp_max(rp, fabs(ws->rp[a]));
    comp += ws->s[a] * ws->lam[a];
  }
  /* stationarity with the dynamics' multipliers (x_0 is fixed: no condition on it); qt as scratch */
  memcpy(ws->qt, ws->rd0, sizeof(double) * COGSYM_OCP_QP_NZ(N, nx, nu));
  for (k = 0; k < N; ++k) {
    double *r = ws->qt + (size_t)k * nz;
    const double *pk = pi + (size_t)k * nx;
    for (i = 0; i < nx; ++i) r[nz + i] -= pk[i];
    for (i = 0; i < nx; ++i) {
      double t = 0.0;
      int l;
      for (l = 0; l < nx; ++l) t += qp->A[(size_t)k * nx * nx + l + (size_t)i * nx] * pk[l];
      r[i] += t;
    }
    for (i = 0; i < nu; ++i) {
      double t = 0.0;
      int l;
      for (l = 0; l < nx; ++l) t += qp->B[(size_t)k * nx * nu + l + (size_t)i * nx] * pk[l];
      r[nx + i] += t;
    }
  }
  for (i = nx; i < COGSYM_OCP_QP_NZ(N, nx, nu); ++i) rd = cogsym_ocp_qp_max(rd, fabs(ws->qt[i]));
  for (k = 0; k < N; ++k) {
    const double *xk = z + (size_t)k * nz, *xn = xk + nz;
    double *ek = ws->re + (size_t)k * nx;
    for (i = 0; i < nx; ++i) ek[i] = qp->c[(size_t)k * nx + i] - xn[i];
    cogsym_ocp_qp_gemm(nx, 1, nx, qp->A + (size_t)k * nx * nx, nx, xk, nx, ek, nx);
    cogsym_ocp_qp_gemm(nx, 1, nu, qp->B + (size_t)k * nx * nu, nx, xk + nx, nu, ek, nx);
    for (i = 0; i < nx; ++i) re = cogsym_ocp_qp_max(re, fabs(ek[i]));
  }
  res[0] = rd;
  res[1] = re;
  res[2] = rp;
  res[3] = ws->m ? comp / ws->m : 0.0;
}

/* Solve. z (COGSYM_OCP_QP_NZ doubles): a start if warm, else it starts at 0 (x_0 = x0 always);
   the solution on return. pi (N nx), lam (COGSYM_OCP_QP_NI: lam >= 0, 0 for a bound that does not
   exist). work, iwork: COGSYM_OCP_QP_WORK doubles, COGSYM_OCP_QP_IWORK ints. iterations and the final
   residuals (stationarity, dynamics, inequalities, complementarity) are returned through the
   pointers (either may be NULL). */
static int cogsym_ocp_qp_solve(const cogsym_ocp_qp *qp, int warm, int max_iter, double tol, double *z, double *pi,
                               double *lam_out, double *work, int *iwork, int *iterations, double *residuals) {
  cogsym_ocp_qp_ws ws;
  int N = qp->N, nx = qp->nx, a, it = 0, status = COGSYM_OCP_QP_MAX_ITER, stalled = 0;
  int nzt = COGSYM_OCP_QP_NZ(N, nx, qp->nu), ni = COGSYM_OCP_QP_NI(N, nx, qp->nu, qp->nc);
  double res[4] = {0.0, 0.0, 0.0, 0.0};
  cogsym_ocp_qp_carve(qp, work, iwork, &ws);
  if (lam_out) memset(lam_out, 0, sizeof(double) * ni);
  if (!cogsym_ocp_qp_setup(qp, &ws)) {  /* a lower bound above its upper one */
    if (iterations) *iterations = 0;
    return COGSYM_OCP_QP_INFEASIBLE;
  }
  if (!warm) memset(z, 0, sizeof(double) * nzt);
  memcpy(z, qp->x0, sizeof(double) * nx);
  memset(pi, 0, sizeof(double) * N * nx);
  for (a = 0; a < ws.m; ++a) {
    ws.s[a] = fmax(ws.h[a] - cogsym_ocp_qp_Gz(qp, &ws, a, z), 1.0);
    ws.lam[a] = 1.0;
  }
  for (it = 0; it <= max_iter; ++it) {
    double step, mu, mu_aff, sigma, zmax = 0.0, lmax = 0.0;
    int j;
    cogsym_ocp_qp_residuals(qp, &ws, z, pi, res);
    mu = res[3];
    for (j = 0; j < nzt; ++j) zmax = cogsym_ocp_qp_max(zmax, fabs(z[j]));
    for (a = 0; a < ws.m; ++a) lmax = cogsym_ocp_qp_max(lmax, ws.lam[a]);
    if (!isfinite(res[0] + res[1] + res[2] + mu + zmax + lmax)) { status = COGSYM_OCP_QP_NUMERICAL; break; }
    if (res[0] <= tol && res[1] <= tol && res[2] <= tol && mu <= tol) { status = COGSYM_OCP_QP_SOLVED; break; }
    if (lmax > COGSYM_OCP_QP_BIG) { status = COGSYM_OCP_QP_INFEASIBLE; break; }
    if (zmax > COGSYM_OCP_QP_BIG) { status = COGSYM_OCP_QP_UNBOUNDED; break; }
    if (it == max_iter) break;
    if ((j = cogsym_ocp_qp_factor(qp, &ws)) != 1) {
      status = j == 0 ? COGSYM_OCP_QP_UNBOUNDED : COGSYM_OCP_QP_NUMERICAL;
      break;
    }
    /* predictor */
    for (a = 0; a < ws.m; ++a) ws.rc[a] = ws.s[a] * ws.lam[a];
    cogsym_ocp_qp_direction(qp, &ws);
    step = cogsym_ocp_qp_max_step(&ws);
    mu_aff = 0.0;
    for (a = 0; a < ws.m; ++a) mu_aff += (ws.s[a] + step * ws.ds[a]) * (ws.lam[a] + step * ws.dlam[a]);
    mu_aff = ws.m ? mu_aff / ws.m : 0.0;
    /* Mehrotra's centring, at most 1: the affine step can raise the complementarity (its ds' dlam term), and
       a target above mu would centre away from the optimum */
    sigma = mu > 0.0 ? fmin(1.0, pow(mu_aff / mu, 3)) : 0.0;
    /* corrector, with the same factorisation; the centring target stays >= tol / 10: a
       complementarity far below tol only makes lam / s, and so the Riccati factors, worse conditioned */
    for (a = 0; a < ws.m; ++a) ws.rc[a] = ws.s[a] * ws.lam[a] + ws.ds[a] * ws.dlam[a] - fmax(sigma * mu, 0.1 * tol);
    cogsym_ocp_qp_direction(qp, &ws);
    step = fmin(1.0, 0.995 * cogsym_ocp_qp_max_step(&ws));
    stalled = step < 1e-12 ? stalled + 1 : 0;
    if (stalled >= 5) { status = COGSYM_OCP_QP_NUMERICAL; break; }
    for (j = 0; j < nzt; ++j) z[j] += step * ws.dz[j];
    for (j = 0; j < N * nx; ++j) pi[j] += step * (ws.pin[j] - pi[j]);
    for (a = 0; a < ws.m; ++a) {
      ws.s[a] += step * ws.ds[a];
      ws.lam[a] += step * ws.dlam[a];
    }
  }
  if (lam_out)
    for (a = 0; a < ws.m; ++a) lam_out[cogsym_ocp_qp_pos(qp, &ws, a)] = ws.lam[a];
  if (iterations) *iterations = it;
  if (residuals) memcpy(residuals, res, sizeof(res));
  return status;
}

#endif
