// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Small dense kernels the per-pixel solvers share: Cholesky on a caller's buffer.
///
/// Eigen's decompositions own their storage; these work in place on a column-major block of
/// a preallocated workspace, so that per-pixel solves allocate nothing.
#pragma once

#include <cmath>
#include <cstddef>
#include <vector>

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

namespace vitrail::dense {

/// \brief Cholesky factor of a principal submatrix \f$ G_{FF} + \rho I \f$ kept up to date as
/// indices enter and leave F — the workhorse of active-set solvers.
///
/// Adding an index costs O(k²) (one forward substitution), removing one O(k²) (a rank-one
/// update of the trailing block), against O(k³) for refactorising. Storage is preallocated by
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

  /// Appends index t. Returns false (and leaves the set unchanged) if the new pivot is not
  /// positive, i.e. G's column t is numerically dependent on the current ones.
  bool add(int t) {
    double* row = tmp_.data();
    const double* gt = g_ + std::size_t(t) * ldg_;
    for (int p = 0; p < k_; ++p) row[p] = gt[idx_[p]];
    // Forward substitution L l = g_F,t, column-oriented (contiguous in L's columns).
    for (int j = 0; j < k_; ++j) {
      const double* cj = col(j);
      const double lj = row[j] / cj[j];
      row[j] = lj;
      for (int i = j + 1; i < k_; ++i) row[i] -= cj[i] * lj;
    }
    double d = gt[t] + ridge_;
    for (int p = 0; p < k_; ++p) d -= row[p] * row[p];
    // A dependent column leaves a pivot of order ridge·(1 + |l|²), far below this threshold
    // (the ridge is ~1e-13 of the diagonal): keep the set's columns independent.
    const double scale = gt[t] + ridge_;
    if (!(d > 1e-10 * scale) || !std::isfinite(d)) return false;
    for (int p = 0; p < k_; ++p) col(p)[k_] = row[p];
    col(k_)[k_] = std::sqrt(d);
    idx_[k_++] = t;
    return true;
  }

  /// Removes the index at position p (later positions move down by one).
  void remove(int p) {
    // Save the column being deleted below the diagonal: it feeds the rank-one update.
    double* v = tmp_.data();
    const int m = k_ - p - 1;
    for (int i = 0; i < m; ++i) v[i] = col(p)[p + 1 + i];
    // Delete row p from columns 0..p-1 (shift rows up) ...
    for (int j = 0; j < p; ++j) {
      double* cj = col(j);
      for (int i = p; i < k_ - 1; ++i) cj[i] = cj[i + 1];
    }
    // ... and column p from the trailing block (shift columns left and rows up).
    for (int j = p; j < k_ - 1; ++j) {
      double* dst = col(j);
      const double* src = col(j + 1);
      for (int i = j; i < k_ - 1; ++i) dst[i] = src[i + 1];
    }
    for (int q = p; q < k_ - 1; ++q) idx_[q] = idx_[q + 1];
    --k_;
    // Trailing block L22 becomes chol(L22 L22ᵀ + v vᵀ): a rank-one update.
    for (int j = 0; j < m; ++j) {
      double* cj = col(p + j);
      const double ljj = cj[p + j];
      const double r = std::sqrt(ljj * ljj + v[j] * v[j]);  // no overflow risk at these scales; hypot is slow
      const double c = r / ljj, s = v[j] / ljj;
      cj[p + j] = r;
      for (int i = j + 1; i < m; ++i) {
        const double lij = (cj[p + i] + s * v[i]) / c;
        v[i] = c * v[i] - s * lij;
        cj[p + i] = lij;
      }
    }
  }

  /// Position of index t in the set, or -1.
  int find(int t) const {
    for (int p = 0; p < k_; ++p)
      if (idx_[p] == t) return p;
    return -1;
  }

  /// Solves (G_FF + ρI) z = r in place, r and z in set order (length k).
  void solve(double* r) const { choleskySolveInPlace(l_.data(), k_, n_, r); }

 private:
  double* col(int j) { return l_.data() + std::size_t(j) * n_; }
  const double* col(int j) const { return l_.data() + std::size_t(j) * n_; }
  const double* g_ = nullptr;
  int n_ = 0, ldg_ = 0, k_ = 0;
  double ridge_ = 0;
  std::vector<double> l_, tmp_;
  std::vector<int> idx_;
};

}  // namespace vitrail::dense
