/* cogsym_ocp_qp.c: the entry points of cogsym's stage-wise QP (cogsym_ocp_qp.h) for Python
 * (cogsym.control.mpc.stage_qp, through cffi), declared in cogsym_ocp_qp_api.h: the solver on
 * blocks passed in (cogsym_ocp_qp_run) and one real-time iteration of the MPC, its stage data by
 * two CasADi Functions and the QP in one call (cogsym_rti_step). cogsym's own C, compiled once per
 * build directory. */
#define _POSIX_C_SOURCE 200809L
#include <pthread.h>
#include "cogsym_ocp_qp.h"
#include "cogsym_ocp_qp_api.h"

int cogsym_ocp_qp_run(int N, int nx, int nu, int nc, const double *H, const double *g, const double *A,
                      const double *B, const double *c, const double *D, const double *dlo, const double *dup,
                      const double *zlo, const double *zup, const double *x0, int warm, int max_iter, double tol,
                      double *z, double *pi, double *lam, double *work, int *iwork, int *iterations,
                      double *residuals) {
  cogsym_ocp_qp qp;
  qp.N = N; qp.nx = nx; qp.nu = nu; qp.nc = nc;
  qp.H = H; qp.g = g; qp.A = A; qp.B = B; qp.c = c; qp.D = D;
  qp.dlo = dlo; qp.dup = dup; qp.zlo = zlo; qp.zup = zup; qp.x0 = x0;
  return cogsym_ocp_qp_solve(&qp, warm, max_iter, tol, z, pi, lam, work, iwork, iterations, residuals);
}
long cogsym_ocp_qp_work_size(int N, int nx, int nu, int nc) { return (long)COGSYM_OCP_QP_WORK(N, nx, nu, nc); }
long cogsym_ocp_qp_iwork_size(int N, int nx, int nu, int nc) { return (long)COGSYM_OCP_QP_IWORK(N, nx, nu, nc); }

static void *cogsym_stage_part_run(void *part) {
  cogsym_stage_part *q = (cogsym_stage_part *)part;
  q->status = q->f(q->arg, q->res, q->iw, q->w, 0);
  return 0;
}

/* One real-time iteration: the stage data at w_bar (two CasADi Functions (w, p) -> (c, A, B, S, D,
   grad), dense, of the stages before half and from half on; with threads = 2 the second on its own
   thread), the QP in dw (dx_0 = 0, rows S + D dw >= 0, lbw - w_bar <= dw <= ubw - w_bar) and
   w_out = w_bar + dw. worst: the largest violation of the linearised constraints at dw, each
   relative to 1 + |its constant| (gaps, rows) or 1 + |w_bar| (bounds). blocks: the data and the
   bounds, cogsym_rti_blocks(N, nx, nu, m) doubles. Returns the QP's status, or -1 if the data
   failed. */
int cogsym_rti_step(cogsym_stage_part *parts, int half, int threads, int N, int nx, int nu, int m,
                    const double *w_bar, const double *p, const double *lbw, const double *ubw, const double *H,
                    int max_iter, double tol, double *w_out, double *blocks, double *work, int *iwork,
                    int *iterations, double *residuals, double *worst) {
  int nz = nx + nu, nw = N * nz + nx, k, i, l, status, j;
  double *c = blocks, *A = c + N * nx, *B = A + N * nx * nx, *S = B + N * nx * nu, *D = S + N * m;
  double *g = D + N * m * nz, *dlo = g + nw, *dup = dlo + N * m, *zlo = dup + N * m, *zup = zlo + nw;
  double *x0 = zup + nw, *pi = x0 + nx, v = 0.0;
  pthread_t second;
  int spawned = 0;
  cogsym_ocp_qp qp;
  for (j = 0; j < 2; ++j) {
    int k0 = j ? half : 0;
    parts[j].arg[0] = w_bar; parts[j].arg[1] = p;
    parts[j].res[0] = c + k0 * nx; parts[j].res[1] = A + k0 * nx * nx; parts[j].res[2] = B + k0 * nx * nu;
    parts[j].res[3] = S + k0 * m; parts[j].res[4] = D + k0 * m * nz; parts[j].res[5] = g + k0 * nz;
  }
  if (threads > 1) spawned = pthread_create(&second, 0, cogsym_stage_part_run, &parts[1]) == 0;
  cogsym_stage_part_run(&parts[0]);
  if (spawned) pthread_join(second, 0);
  else cogsym_stage_part_run(&parts[1]);
  if (parts[0].status || parts[1].status) return -1;
  for (i = 0; i < N * m; ++i) { dlo[i] = -S[i]; dup[i] = HUGE_VAL; }
  for (i = 0; i < nw; ++i) { zlo[i] = lbw[i] - w_bar[i]; zup[i] = ubw[i] - w_bar[i]; }
  for (i = 0; i < nx; ++i) x0[i] = 0.0;
  qp.N = N; qp.nx = nx; qp.nu = nu; qp.nc = m;
  qp.H = H; qp.g = g; qp.A = A; qp.B = B; qp.c = c; qp.D = D;
  qp.dlo = dlo; qp.dup = dup; qp.zlo = zlo; qp.zup = zup; qp.x0 = x0;
  status = cogsym_ocp_qp_solve(&qp, 0, max_iter, tol, w_out, pi, 0, work, iwork, iterations, residuals);
  /* w_out holds dw: its linearised constraints' violation, then w_bar + dw */
  for (k = 0; k < N; ++k) {
    const double *dx = w_out + k * nz, *du = dx + nx, *dxn = dx + nz;
    for (i = 0; i < nx; ++i) {
      double t = c[k * nx + i] - dxn[i];
      for (l = 0; l < nx; ++l) t += A[k * nx * nx + i + l * nx] * dx[l];
      for (l = 0; l < nu; ++l) t += B[k * nx * nu + i + l * nx] * du[l];
      v = cogsym_ocp_qp_max(v, fabs(t) / (1.0 + fabs(c[k * nx + i])));
    }
    for (i = 0; i < m; ++i) {
      double t = S[k * m + i];
      for (l = 0; l < nz; ++l) t += D[k * m * nz + i + l * m] * dx[l];
      v = cogsym_ocp_qp_max(v, -t / (1.0 + fabs(S[k * m + i])));
    }
  }
  for (i = 0; i < nw; ++i) {
    double scale = 1.0 + fabs(w_bar[i]);
    v = cogsym_ocp_qp_max(v, fmax(zlo[i] - w_out[i], w_out[i] - zup[i]) / scale);
    w_out[i] += w_bar[i];
  }
  *worst = v;
  return status;
}
long cogsym_rti_blocks(int N, int nx, int nu, int m) { return (long)COGSYM_RTI_BLOCKS(N, nx, nu, m); }
