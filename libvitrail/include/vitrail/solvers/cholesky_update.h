// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Growing and shrinking a Cholesky factor by one variable, and solving with it, on a
/// caller's buffer — the one implementation every active-set solver uses (NNLS through
/// `dense::ActiveCholesky`, the homotopy of Algorithm 1's coding step, `L1BallSolver`).
///
/// Active-set solvers add and remove one variable at a time; refactorising the active Gram
/// block each time would cost O(k³) per step where these cost O(k²). Storage convention: the
/// factor L of \f$ G = L L^\top \f$ is the lower triangle of a column-major k×k block with
/// leading dimension lda; the strict upper triangle is scratch and must not be read. Nothing
/// here allocates, so the per-pixel solves built on it allocate nothing either.
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <cstddef>

namespace vitrail::dense {

/// Appends a variable to the factor of a k×k block: on entry `g` holds the new column's
/// off-diagonal entries \f$ G_{A,j} \f$ (length k) and `gjj` its diagonal \f$ G_{jj} \f$ (plus
/// any ridge). On success L becomes the (k+1)×(k+1) factor and `g` holds \f$ L^{-1} G_{A,j} \f$.
/// Returns false, leaving L unchanged (`g` still holds \f$ L^{-1} G_{A,j} \f$), when the new
/// variable is numerically dependent on the others,
/// \f$ G_{jj} - \|L^{-1} G_{A,j}\|^2 \le \text{relTol} \cdot G_{jj} \f$, or the data are not finite.
inline bool choleskyAppend(double* L, int k, int lda, double* g, double gjj, double relTol = 1e-10) {
  // Forward substitution L l = g, walked by columns (contiguous in this storage).
  for (int p = 0; p < k; ++p) {
    const double* cp = L + std::size_t(p) * lda;
    const double lp = g[p] / cp[p];
    g[p] = lp;
    for (int i = p + 1; i < k; ++i) g[i] -= cp[i] * lp;
  }
  double d2 = gjj;
  for (int p = 0; p < k; ++p) d2 -= g[p] * g[p];
  if (!(gjj > 0.0) || !(d2 > relTol * gjj) || !std::isfinite(d2)) return false;
  for (int p = 0; p < k; ++p) L[std::size_t(p) * lda + k] = g[p];
  L[std::size_t(k) * lda + k] = std::sqrt(d2);
  return true;
}

/// Removes variable `p` (0 ≤ p < k) from the factor of a k×k block: L becomes the
/// (k−1)×(k−1) factor of G with row and column p deleted. Deleting row p of L leaves
/// \f$ G' = M M^\top \f$ with M (k−1)×k carrying one entry above the diagonal in each column
/// after p; Givens rotations from the right (which leave \f$ M M^\top \f$ unchanged) restore
/// the triangle. O(k²), no allocation.
inline void choleskyRemove(double* L, int k, int lda, int p) {
  // Shift rows p+1..k-1 up by one in every column that has them.
  for (int c = 0; c < k; ++c) {
    double* col = L + std::size_t(c) * lda;
    const int first = c > p ? c - 1 : p;  // first destination row of column c
    for (int r = first; r < k - 1; ++r) col[r] = col[r + 1];
  }
  // Column c (> p) now holds a non-zero at row c-1: rotate columns (i, i+1) to clear (i, i+1).
  for (int i = p; i < k - 1; ++i) {
    double* ci = L + std::size_t(i) * lda;
    double* cn = L + std::size_t(i + 1) * lda;
    const double a = ci[i], b = cn[i];
    // Not std::hypot (glibc's guards against overflow cost ~3 % of a natural-light eq. (10) run):
    // a factor's entries are square roots of Gram entries, far from double's range limits.
    const double r = std::sqrt(a * a + b * b);
    if (r == 0.0) continue;
    const double inv = 1.0 / r, cs = a * inv, sn = b * inv;
    ci[i] = r;
    cn[i] = 0.0;
    for (int t = i + 1; t < k - 1; ++t) {
      const double x = ci[t], y = cn[t];
      ci[t] = cs * x + sn * y;
      cn[t] = -sn * x + cs * y;
    }
  }
}

/// Solves \f$ L^\top z = r \f$ in place (the backward half of `choleskySolve`): after a failed
/// `choleskyAppend`, g holds \f$ L^{-1} G_{A,j} \f$ and this turns it into \f$ G_{AA}^{-1} G_{A,j} \f$.
inline void choleskySolveBackward(const double* L, int k, int lda, double* r) {
  using CVec = Eigen::Map<const Eigen::VectorXd>;
  for (int j = k - 1; j >= 0; --j) {
    const double* cj = L + std::size_t(j) * lda;
    const int len = k - j - 1;
    double acc = r[j];
    if (len > 0) acc -= CVec(cj + j + 1, len).dot(CVec(r + j + 1, len));
    r[j] = acc / cj[j];
  }
}

/// Solves \f$ L L^\top z = r \f$ in place (r becomes z). Column sweeps with the inner loops (an
/// axpy forward, a dot product backward) handed to Eigen, which vectorises both: active-set
/// methods solve with their factor two or more times per step. The sweeps multiply by the
/// diagonal's reciprocals, formed first: k independent divisions overlap in the pipeline,
/// where dividing in the sweeps puts 2k of them on the solve's dependency chain (at the k ≈ 10–30
/// of a pixel's code, that chain was half the solve's time).
inline void choleskySolve(const double* L, int k, int lda, double* r) {
  using Vec = Eigen::Map<Eigen::VectorXd>;
  using CVec = Eigen::Map<const Eigen::VectorXd>;
  constexpr int kStack = 256;
  if (k > kStack) {
    for (int j = 0; j < k; ++j) {
      const double* cj = L + std::size_t(j) * lda;
      const double zj = r[j] / cj[j];
      r[j] = zj;
      const int len = k - j - 1;
      if (len > 0) Vec(r + j + 1, len) -= zj * CVec(cj + j + 1, len);
    }
    choleskySolveBackward(L, k, lda, r);
    return;
  }
  double inv[kStack];
  for (int j = 0; j < k; ++j) inv[j] = 1.0 / L[std::size_t(j) * lda + j];
  for (int j = 0; j < k; ++j) {
    const double* cj = L + std::size_t(j) * lda;
    const double zj = r[j] * inv[j];
    r[j] = zj;
    const int len = k - j - 1;
    if (len > 0) Vec(r + j + 1, len) -= zj * CVec(cj + j + 1, len);
  }
  for (int j = k - 1; j >= 0; --j) {
    const double* cj = L + std::size_t(j) * lda;
    const int len = k - j - 1;
    double acc = r[j];
    if (len > 0) acc -= CVec(cj + j + 1, len).dot(CVec(r + j + 1, len));
    r[j] = acc * inv[j];
  }
}

}  // namespace vitrail::dense
