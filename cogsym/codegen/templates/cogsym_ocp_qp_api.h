/* cogsym_ocp_qp_api.h: the entry points of cogsym_ocp_qp.c, included by it (the compiler holds the
   definitions to these declarations) and read as they are by cffi (cogsym.control.mpc.stage_qp's
   cdef): plain declarations only, no preprocessor lines. */

int cogsym_ocp_qp_run(int N, int nx, int nu, int nc, const double *H, const double *g, const double *A,
                      const double *B, const double *c, const double *D, const double *dlo, const double *dup,
                      const double *zlo, const double *zup, const double *x0, int warm, int max_iter, double tol,
                      double *z, double *pi, double *lam, double *work, int *iwork, int *iterations,
                      double *residuals);
long cogsym_ocp_qp_work_size(int N, int nx, int nu, int nc);
long cogsym_ocp_qp_iwork_size(int N, int nx, int nu, int nc);

/* a CasADi Function (w, p) -> (c, A, B, S, D, grad) of the stage data of some stages */
typedef int (*cogsym_stage_data)(const double **arg, double **res, long long *iw, double *w, int mem);

/* one such Function with its own work (its sz_arg, sz_res, sz_iw and sz_w entries); arg and res
   are set by cogsym_rti_step, status is what the call returned */
typedef struct {
  cogsym_stage_data f;
  const double **arg;
  double **res;
  long long *iw;
  double *w;
  int status;
} cogsym_stage_part;

int cogsym_rti_step(cogsym_stage_part *parts, int half, int threads, int N, int nx, int nu, int m,
                    const double *w_bar, const double *p, const double *lbw, const double *ubw, const double *H,
                    int max_iter, double tol, double *w_out, double *blocks, double *work, int *iwork,
                    int *iterations, double *residuals, double *worst);
long cogsym_rti_blocks(int N, int nx, int nu, int m);
