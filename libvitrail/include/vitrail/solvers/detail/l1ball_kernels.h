// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Small in-place kernels of the l1-ball solver (`l1ball.h`): growing and shrinking a
/// Cholesky factor by one variable, and the Euclidean projection onto the capped simplex.
///
/// Storage convention as in `dense.h`: the factor L of \f$ H = L L^\top \f$ is the lower triangle
/// of a column-major k×k block with leading dimension lda; the strict upper triangle is scratch.
/// Nothing here allocates, so the per-pixel solves that use them allocate nothing either.
#pragma once

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <functional>

namespace vitrail::detail {

/// Appends one variable to the factor of a k×k block (the active-set solver adds variables one
/// at a time: O(k²) here against O(k³) for refactorising). On entry `h` holds the new column's
/// entries \f$ H_{F,j} \f$ (length k) and `hjj` its diagonal. On success L becomes the (k+1)×(k+1)
/// factor and `h` holds \f$ L^{-1} H_{F,j} \f$. Returns false, leaving L as it was, when the new
/// variable is numerically dependent on the others, \f$ h_{jj} - \|L^{-1} H_{F,j}\|^2 \le
/// \text{relTol}\cdot h_{jj} \f$, or when the data are not finite.
inline bool cholAppendRow(double* L, int k, int lda, double* h, double hjj, double relTol) {
  // Forward substitution L l = h, walked by columns (contiguous in this storage).
  for (int p = 0; p < k; ++p) {
    const double* cp = L + std::size_t(p) * lda;
    const double lp = h[p] / cp[p];
    h[p] = lp;
    for (int i = p + 1; i < k; ++i) h[i] -= cp[i] * lp;
  }
  double d2 = hjj;
  for (int p = 0; p < k; ++p) d2 -= h[p] * h[p];
  if (!(hjj > 0.0) || !(d2 > relTol * hjj) || !std::isfinite(d2)) return false;
  for (int p = 0; p < k; ++p) L[std::size_t(p) * lda + k] = h[p];
  L[std::size_t(k) * lda + k] = std::sqrt(d2);
  return true;
}

/// Deletes variable p (0 ≤ p < k) from the factor of a k×k block: L becomes the (k−1)×(k−1)
/// factor of H without row and column p. Removing row p of L leaves \f$ M M^\top = H' \f$ with
/// M (k−1)×k carrying one entry above the diagonal in each column after p; Givens rotations
/// applied from the right (they leave \f$ M M^\top \f$ unchanged) restore the triangle. O(k²).
inline void cholDeleteVariable(double* L, int k, int lda, int p) {
  for (int c = 0; c < k; ++c) {
    double* col = L + std::size_t(c) * lda;
    const int first = c > p ? c - 1 : p;  // first destination row of column c
    for (int r = first; r < k - 1; ++r) col[r] = col[r + 1];
  }
  for (int i = p; i < k - 1; ++i) {
    double* ci = L + std::size_t(i) * lda;
    double* cn = L + std::size_t(i + 1) * lda;
    const double a = ci[i], b = cn[i];
    const double r = std::hypot(a, b);
    if (r == 0.0) continue;
    const double cs = a / r, sn = b / r;
    ci[i] = r;
    cn[i] = 0.0;
    for (int t = i + 1; t < k - 1; ++t) {
      const double x = ci[t], y = cn[t];
      ci[t] = cs * x + sn * y;
      cn[t] = -sn * x + cs * y;
    }
  }
}

/// Solves \f$ L L^\top z = r \f$ in place (r becomes z), L from `cholAppendRow` / `dense.h`. Same
/// sweeps as `dense::choleskySolveInPlace`, with the inner loops (an axpy forward, a dot
/// product backward) handed to Eigen, which vectorises both: the active-set method solves
/// with its factor two or more times per step.
inline void cholSolve(const double* L, int k, int lda, double* r) {
  using Vec = Eigen::Map<Eigen::VectorXd>;
  using CVec = Eigen::Map<const Eigen::VectorXd>;
  for (int j = 0; j < k; ++j) {
    const double* cj = L + std::size_t(j) * lda;
    const double zj = r[j] / cj[j];
    r[j] = zj;
    const int len = k - j - 1;
    if (len > 0) Vec(r + j + 1, len) -= zj * CVec(cj + j + 1, len);
  }
  for (int j = k - 1; j >= 0; --j) {
    const double* cj = L + std::size_t(j) * lda;
    const int len = k - j - 1;
    double acc = r[j];
    if (len > 0) acc -= CVec(cj + j + 1, len).dot(CVec(r + j + 1, len));
    r[j] = acc / cj[j];
  }
}

/// Solves \f$ L^\top z = r \f$ in place (the backward half of `cholSolve`): after a failed
/// `cholAppendRow`, h holds \f$ L^{-1} H_{F,j} \f$ and this turns it into \f$ H_{FF}^{-1} H_{F,j} \f$.
inline void cholSolveBackward(const double* L, int k, int lda, double* r) {
  using CVec = Eigen::Map<const Eigen::VectorXd>;
  for (int j = k - 1; j >= 0; --j) {
    const double* cj = L + std::size_t(j) * lda;
    const int len = k - j - 1;
    double acc = r[j];
    if (len > 0) acc -= CVec(cj + j + 1, len).dot(CVec(r + j + 1, len));
    r[j] = acc / cj[j];
  }
}

/// Euclidean projection of v (length n) onto \f$ \{x \ge 0,\ \sum_i x_i \le \mu\} \f$ (μ ≥ 0,
/// +∞ allowed), written to x (may alias v). `buf` is scratch of length n. If clipping at zero
/// already satisfies the cap, that is the projection; otherwise the cap binds and
/// \f$ x = \max(v - \tau, 0) \f$ with τ > 0 solving \f$ \sum_i \max(v_i - \tau, 0) = \mu \f$,
/// found by sorting the positive entries (Held, Wolfe & Crowder 1974). O(n log n).
inline void projectCappedSimplex(const double* v, int n, double mu, double* x, double* buf) {
  double sum = 0;
  int m = 0;
  for (int i = 0; i < n; ++i)
    if (v[i] > 0) sum += v[i], buf[m++] = v[i];
  if (sum <= mu) {
    for (int i = 0; i < n; ++i) x[i] = v[i] > 0 ? v[i] : 0.0;
    return;
  }
  std::sort(buf, buf + m, std::greater<double>());
  double cum = 0, tau = 0;
  for (int j = 0; j < m; ++j) {
    cum += buf[j];
    const double t = (cum - mu) / (j + 1);
    if (j + 1 == m || buf[j + 1] <= t) {
      tau = t;
      break;
    }
  }
  for (int i = 0; i < n; ++i) x[i] = std::max(v[i] - tau, 0.0);
}

}  // namespace vitrail::detail
