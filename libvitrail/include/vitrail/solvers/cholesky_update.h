// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Growing and shrinking a Cholesky factor by one variable, on a caller's buffer.
///
/// Active-set solvers (the homotopy of Algorithm 1's coding step) add and remove one variable
/// at a time; refactorising the active Gram block each time would cost O(k³) per step where
/// these cost O(k²). Same storage convention as `dense.h`: the factor L of \f$ G = L L^\top \f$
/// is the lower triangle of a column-major k×k block with leading dimension lda; the strict
/// upper triangle is scratch and must not be read.
#pragma once

#include <cmath>
#include <cstddef>

namespace vitrail::dense {

/// Appends a variable to the factor of a k×k block: on entry `g` holds the new column's
/// off-diagonal entries \f$ G_{A,j} \f$ (length k) and `gjj` its diagonal \f$ G_{jj} \f$.
/// On success L becomes the (k+1)×(k+1) factor and `g` is overwritten by \f$ L^{-1} G_{A,j} \f$.
/// Returns false, leaving L unchanged, if the new variable is numerically dependent on the
/// others: \f$ G_{jj} - \|L^{-1} G_{A,j}\|^2 \le \text{relTol} \cdot G_{jj} \f$.
inline bool choleskyAppend(double* L, int k, int lda, double* g, double gjj, double relTol = 1e-10) {
  // Forward substitution L l = g, walked by columns (contiguous).
  for (int p = 0; p < k; ++p) {
    const double* cp = L + std::size_t(p) * lda;
    const double lp = g[p] / cp[p];
    g[p] = lp;
    for (int i = p + 1; i < k; ++i) g[i] -= cp[i] * lp;
  }
  double d2 = gjj;
  for (int p = 0; p < k; ++p) d2 -= g[p] * g[p];
  if (!(d2 > relTol * gjj) || !std::isfinite(d2)) return false;
  for (int p = 0; p < k; ++p) L[std::size_t(p) * lda + k] = g[p];
  L[std::size_t(k) * lda + k] = std::sqrt(d2);
  return true;
}

/// Removes variable `p` (0 ≤ p < k) from the factor of a k×k block: L becomes the
/// (k−1)×(k−1) factor of G with row and column p deleted. Deleting row p of L leaves
/// \f$ G' = \tilde L \tilde L^\top \f$ with one non-zero above the diagonal in each column
/// after p; Givens rotations from the right (which leave \f$ \tilde L \tilde L^\top \f$
/// unchanged) restore the triangle. O(k²), no allocation.
inline void choleskyRemove(double* L, int k, int lda, int p) {
  // Shift rows p+1..k-1 up by one in every column that has them.
  for (int c = 0; c < k; ++c) {
    double* col = L + std::size_t(c) * lda;
    const int first = c > p ? c - 1 : p;  // first row of column c that moves
    for (int r = first; r < k - 1; ++r) col[r] = col[r + 1];
  }
  // Column c (> p) now holds a non-zero at row c-1: rotate columns (i, i+1) to clear (i, i+1).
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

}  // namespace vitrail::dense
