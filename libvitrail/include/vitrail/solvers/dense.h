// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Small dense kernels the per-pixel solvers share: Cholesky on a caller's buffer, and
/// `ActiveCholesky`, a factor kept up to date as an active set changes (updates in cholesky_update.h).
///
/// Eigen's decompositions own their storage; these work in place on a column-major block of
/// a preallocated workspace, so that per-pixel solves allocate nothing.
#pragma once

#include <cmath>
#include <cstddef>
#include <vector>

#include "vitrail/solvers/cholesky_update.h"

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

/// Solves \f$ L L^\top z = r \f$ in place (r becomes z), L from `choleskyInPlace`
/// (`choleskySolve` of cholesky_update.h under the name this header has always had).
inline void choleskySolveInPlace(const double* L, int k, int lda, double* r) { choleskySolve(L, k, lda, r); }

}  // namespace vitrail::dense

namespace vitrail::dense {

/// \brief Cholesky factor of a principal submatrix \f$ G_{FF} + \rho I \f$ kept up to date as
/// indices enter and leave F — the workhorse of active-set solvers.
///
/// Adding an index costs O(k²) (one forward substitution), removing one O(k²) (Givens
/// rotations, cholesky_update.h), against O(k³) for refactorising. Storage is preallocated by
/// `reset` (k ≤ n); no member function allocates afterwards.
class ActiveCholesky {
 public:
  /// Starts an empty set over the n×n column-major matrix G (leading dimension ldg, not
  /// copied: it must outlive the factor). `ridge` is added to every diagonal entry.
  void reset(const double* G, int n, int ldg, double ridge) {
    g_ = G;
    n_ = n;
    ldg_ = ldg;
    ridge_ = ridge;
    k_ = 0;
    if (int(l_.size()) < n * n) l_.assign(std::size_t(n) * n, 0.0);
    if (int(idx_.size()) < n) idx_.assign(n, 0), tmp_.assign(n, 0.0);
  }
  int size() const { return k_; }
  /// Index (into G) of position p of the set.
  int index(int p) const { return idx_[p]; }
  const int* indices() const { return idx_.data(); }

  /// Pivot threshold of `add` by default: a dependent column leaves a pivot of order
  /// ridge·(1 + |l|²), far below this (the ridge is ~1e-13 of the diagonal), so the set's
  /// columns stay independent.
  static constexpr double kDependent = 1e-10;

  /// Appends index t. Returns false (and leaves the set unchanged) if the new pivot is not
  /// above relTol × (G_tt + ridge), i.e. G's column t is numerically dependent on the current
  /// ones. A smaller relTol (down to a few ε) admits nearly dependent columns, whose pivot the
  /// ridge keeps positive: the factor then solves the ridged system, which iterative
  /// refinement against G itself can correct.
  bool add(int t, double relTol = kDependent) {
    double* row = tmp_.data();
    const double* gt = g_ + std::size_t(t) * ldg_;
    for (int p = 0; p < k_; ++p) row[p] = gt[idx_[p]];
    if (!choleskyAppend(l_.data(), k_, n_, row, gt[t] + ridge_, relTol)) return false;
    idx_[k_++] = t;
    return true;
  }

  /// Removes the index at position p (later positions move down by one).
  void remove(int p) {
    choleskyRemove(l_.data(), k_, n_, p);
    for (int q = p; q < k_ - 1; ++q) idx_[q] = idx_[q + 1];
    --k_;
  }

  /// Position of index t in the set, or -1.
  int find(int t) const {
    for (int p = 0; p < k_; ++p)
      if (idx_[p] == t) return p;
    return -1;
  }

  /// Solves (G_FF + ρI) z = r in place, r and z in set order (length k).
  void solve(double* r) const { choleskySolve(l_.data(), k_, n_, r); }
  double ridge() const { return ridge_; }

 private:
  const double* g_ = nullptr;
  int n_ = 0, ldg_ = 0, k_ = 0;
  double ridge_ = 0;
  std::vector<double> l_, tmp_;
  std::vector<int> idx_;
};

}  // namespace vitrail::dense
