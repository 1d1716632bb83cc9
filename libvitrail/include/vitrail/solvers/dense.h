// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Small dense kernels the per-pixel solvers share: Cholesky on a caller's buffer.
///
/// Eigen's decompositions own their storage; these work in place on a column-major block of
/// a preallocated workspace, so that per-pixel solves allocate nothing.
#pragma once

#include <cmath>
#include <cstddef>

namespace vitrail::dense {

/// Cholesky factorisation \f$ A = L L^\top \f$ in place (lower triangle of a column-major k×k
/// block with leading dimension lda). Returns false if A is not numerically positive definite.
inline bool choleskyInPlace(double* A, int k, int lda) {
  for (int j = 0; j < k; ++j) {
    double* cj = A + std::size_t(j) * lda;
    // Left-looking: column j -= L[j:k, 0:j] * L[j, 0:j]^T, walked by columns (contiguous).
    for (int p = 0; p < j; ++p) {
      const double* cp = A + std::size_t(p) * lda;
      const double ljp = cp[j];
      if (ljp == 0.0) continue;
      for (int i = j; i < k; ++i) cj[i] -= cp[i] * ljp;
    }
    const double d = cj[j];
    if (!(d > 0.0) || !std::isfinite(d)) return false;
    const double s = std::sqrt(d), inv = 1.0 / s;
    cj[j] = s;
    for (int i = j + 1; i < k; ++i) cj[i] *= inv;
  }
  return true;
}

/// Solves \f$ L L^\top z = r \f$ in place (r becomes z), L from `choleskyInPlace`.
inline void choleskySolveInPlace(const double* L, int k, int lda, double* r) {
  for (int j = 0; j < k; ++j) {
    const double* cj = L + std::size_t(j) * lda;
    const double zj = r[j] / cj[j];
    r[j] = zj;
    for (int i = j + 1; i < k; ++i) r[i] -= cj[i] * zj;
  }
  for (int j = k - 1; j >= 0; --j) {
    const double* cj = L + std::size_t(j) * lda;
    double acc = r[j];
    for (int i = j + 1; i < k; ++i) acc -= cj[i] * r[i];
    r[j] = acc / cj[j];
  }
}

}  // namespace vitrail::dense
