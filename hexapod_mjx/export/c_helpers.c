/* The helper functions of the C that `hexapod_mjx.export.c_codegen` generates from a jaxpr:
 * NaN-propagating max, min and sign, XLA's float-to-int conversion and total order for sorting,
 * and the linear algebra of LAPACK's reference routines (getf2 for the LU with partial pivoting,
 * forward and back substitution for triangular_solve, geqr2 / org2r for the Householder QR).
 *
 * c_codegen copies into a translation unit only the helpers it uses: each one starts at a line
 * "// helper: NAME" (with " (needs: OTHER ...)" when it calls other helpers) and runs to the next
 * such line. The #include lines below are the headers every generated unit includes. This file
 * compiles on its own (a test checks it) and is shipped as package data. */

#include <float.h>
#include <math.h>
#include <stdbool.h>
#include <stdint.h>
#include <string.h>

// helper: hx_max
static inline double hx_max(double a, double b) {
  if (a != a) return a;
  if (b != b) return b;
  return a >= b ? a : b;
}

// helper: hx_min
static inline double hx_min(double a, double b) {
  if (a != a) return a;
  if (b != b) return b;
  return a <= b ? a : b;
}

// helper: hx_sign
static inline double hx_sign(double a) {
  if (a != a || a == 0.0) return a;
  return a > 0.0 ? 1.0 : -1.0;
}

// helper: hx_to_i64
static inline int64_t hx_to_i64(double a, double lo, double hi) {
  if (a != a) return 0;
  if (a <= lo) return (int64_t)lo;
  if (a >= hi) return (int64_t)hi;
  return (int64_t)a;
}

// helper: hx_total_lt
static inline bool hx_total_lt(double a, double b) {
  int64_t x, y;
  memcpy(&x, &a, sizeof x);
  memcpy(&y, &b, sizeof y);
  if (x < 0) x ^= INT64_MAX;
  if (y < 0) y ^= INT64_MAX;
  return x < y;
}

// helper: hx_lu
/* LU with partial pivoting (LAPACK getf2): a (m, n) -> lu, pivots, permutation. */
static void hx_lu(const double *a, double *lu, int32_t *piv, int32_t *perm, int m, int n) {
  int k = m < n ? m : n;
  for (int i = 0; i < m * n; i++) lu[i] = a[i];
  for (int i = 0; i < m; i++) perm[i] = i;
  for (int j = 0; j < k; j++) {
    int p = j;
    double best = fabs(lu[j * n + j]);
    for (int i = j + 1; i < m; i++) {
      double v = fabs(lu[i * n + j]);
      if (v > best) {
        best = v;
        p = i;
      }
    }
    piv[j] = p;
    if (lu[p * n + j] != 0.0) {
      if (p != j) {
        for (int c = 0; c < n; c++) {
          double t = lu[j * n + c];
          lu[j * n + c] = lu[p * n + c];
          lu[p * n + c] = t;
        }
      }
      double d = lu[j * n + j];
      for (int i = j + 1; i < m; i++) lu[i * n + j] /= d;
    }
    if (p != j) {
      int32_t t = perm[j];
      perm[j] = perm[p];
      perm[p] = t;
    }
    for (int i = j + 1; i < m; i++) {
      double l = lu[i * n + j];
      for (int c = j + 1; c < n; c++) lu[i * n + c] -= l * lu[j * n + c];
    }
  }
}

// helper: hx_trsv
/* op(a) x = b for one vector (stride s) with a (m, m): forward or back substitution. */
static void hx_trsv(const double *a, const double *b, double *x, int m, int s, int lower, int trans,
                    int unit) {
  int low = lower != trans;
  for (int t = 0; t < m; t++) {
    int i = low ? t : m - 1 - t;
    double v = b[i * s];
    if (low) {
      for (int k = 0; k < i; k++) v -= (trans ? a[k * m + i] : a[i * m + k]) * x[k * s];
    } else {
      for (int k = m - 1; k > i; k--) v -= (trans ? a[k * m + i] : a[i * m + k]) * x[k * s];
    }
    x[i * s] = unit ? v : v / a[i * m + i];
  }
}

// helper: hx_trsm (needs: hx_trsv)
/* triangular_solve: left: op(a) x = b, b (m, n); right: x op(a) = b, b (n, m). */
static void hx_trsm(const double *a, const double *b, double *x, int m, int n, int left, int lower,
                    int trans, int unit) {
  if (left) {
    for (int c = 0; c < n; c++) hx_trsv(a, b + c, x + c, m, n, lower, trans, unit);
  } else {
    for (int r = 0; r < n; r++) hx_trsv(a, b + r * m, x + r * m, m, 1, lower, !trans, unit);
  }
}

// helper: hx_qr
static double hx_nrm2(const double *x, int n, int s) {
  double scale = 0.0, ssq = 1.0;
  for (int i = 0; i < n; i++) {
    double v = x[i * s];
    if (v != 0.0) {
      double ax = fabs(v);
      if (scale < ax) {
        ssq = 1.0 + ssq * (scale / ax) * (scale / ax);
        scale = ax;
      } else {
        ssq += (ax / scale) * (ax / scale);
      }
    }
  }
  return scale * sqrt(ssq);
}

static double hx_lapy2(double x, double y) {
  double ax = fabs(x), ay = fabs(y);
  double w = ax > ay ? ax : ay, z = ax < ay ? ax : ay;
  if (z == 0.0 || w > DBL_MAX) return w;
  return w * sqrt(1.0 + (z / w) * (z / w));
}

/* H = I - tau v v^T applied from the left to c (rows r, columns nc, row stride ld), v stride ld. */
static void hx_larf(const double *v, double tau, double *c, int r, int nc, int ld) {
  if (tau == 0.0) return;
  for (int j = 0; j < nc; j++) {
    double w = 0.0;
    for (int i = 0; i < r; i++) w += c[i * ld + j] * v[i * ld];
    double t = -tau * w;
    for (int i = 0; i < r; i++) c[i * ld + j] += v[i * ld] * t;
  }
}

/* Householder QR (LAPACK geqr2 + org2r): a (m, n) -> q (m, qc), r (rr, n); work: m * n + n. */
static void hx_qr(const double *a, double *q, double *r, double *work, int m, int n, int full) {
  int k = m < n ? m : n, qc = full ? m : k, rr = full ? m : k;
  double *w = work, *tau = work + m * n;
  for (int i = 0; i < m * n; i++) w[i] = a[i];
  for (int i = 0; i < k; i++) {
    double *alpha = w + i * n + i;
    tau[i] = 0.0;
    if (m - i > 1) {
      double xnorm = hx_nrm2(alpha + n, m - i - 1, n);
      if (xnorm != 0.0) {
        double beta = -copysign(hx_lapy2(*alpha, xnorm), *alpha);
        tau[i] = (beta - *alpha) / beta;
        double scal = 1.0 / (*alpha - beta);
        for (int l = 1; l < m - i; l++) alpha[l * n] *= scal;
        *alpha = beta;
      }
    }
    if (i < n - 1) {
      double aii = *alpha;
      *alpha = 1.0;
      hx_larf(alpha, tau[i], alpha + 1, m - i, n - i - 1, n);
      *alpha = aii;
    }
  }
  for (int i = 0; i < rr; i++)
    for (int j = 0; j < n; j++) r[i * n + j] = (i < m && j >= i) ? w[i * n + j] : 0.0;
  for (int i = 0; i < m; i++)
    for (int j = 0; j < qc; j++) q[i * qc + j] = j < k ? w[i * n + j] : (i == j ? 1.0 : 0.0);
  for (int i = k - 1; i >= 0; i--) {
    double *d = q + i * qc + i;
    if (i < qc - 1) {
      *d = 1.0;
      hx_larf(d, tau[i], d + 1, m - i, qc - i - 1, qc);
    }
    for (int l = 1; l < m - i; l++) d[l * qc] *= -tau[i];
    *d = 1.0 - tau[i];
    for (int l = 0; l < i; l++) q[l * qc + i] = 0.0;
  }
}
