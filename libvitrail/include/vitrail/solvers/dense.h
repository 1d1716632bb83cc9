// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Small dense kernels the per-pixel solvers share: Cholesky on a caller's buffer,
/// `ActiveCholesky`, a factor kept up to date as an active set changes (updates in cholesky_update.h),
/// and `productColumns`, a matrix product whose columns do not depend on what they are batched with.
///
/// Eigen's decompositions own their storage; these work in place on a column-major block of
/// a preallocated workspace, so that per-pixel solves allocate nothing.
#pragma once

#include <cmath>
#include <algorithm>
#include <cstddef>
#include <vector>

#include "vitrail/solvers/cholesky_update.h"

#ifdef __FMA__
#include <immintrin.h>
#endif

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

/// A matrix stored for `productColumns`: panels of 32 consecutive rows, each panel's 32 × depth
/// block contiguous in column order (the last panel zero-padded). A panel (20 KB at depth 81)
/// is read once and stays in L1 while every column of a batch uses it.
struct RowPanels {
  static constexpr int kRows = 32;
  std::ptrdiff_t rows = 0, depth = 0;
  std::ptrdiff_t live = 0;  ///< rows from here on are zero (products skip them)
  std::vector<double> data;
  /// From a column-major rows × depth matrix with leading dimension lda.
  void assign(const double* A, std::ptrdiff_t rows_, std::ptrdiff_t depth_, std::ptrdiff_t lda) {
    rows = rows_;
    depth = depth_;
    const std::ptrdiff_t panels = (rows + kRows - 1) / kRows;
    data.assign(std::size_t(panels * kRows * depth), 0.0);
    for (std::ptrdiff_t p = 0; p < panels; ++p)
      for (std::ptrdiff_t i = 0; i < depth; ++i)
        for (int r = 0; r < kRows && p * kRows + r < rows; ++r)
          data[std::size_t((p * depth + i) * kRows + r)] = A[i * lda + p * kRows + r];
    live = 0;
    for (std::ptrdiff_t r = rows - 1; r >= 0 && live == 0; --r)
      for (std::ptrdiff_t i = 0; i < depth && live == 0; ++i)
        if (A[i * lda + r] != 0.0) live = r + 1;
  }
  /// Row r's depth values, replaced.
  void setRow(std::ptrdiff_t r, const double* values) {
    double* base = data.data() + (r / kRows) * kRows * depth + r % kRows;
    for (std::ptrdiff_t i = 0; i < depth; ++i) base[i * kRows] = values[i];
    if (r >= live) live = r + 1;  // (a row set to zero keeps the watermark: still exact)
  }
};

/// \f$ C_{:,j} = A\,B_{:,j} \f$ for j < m: A (rows × depth) in `RowPanels` form, B depth × m and
/// C rows × m column-major with leading dimensions ldb, ldc (C must not overlap B).
///
/// Every entry is accumulated over the depth in ascending order whatever m is, so a column
/// has the same bits formed alone or in any batch (a GEMM's blocking, or its switch to a
/// matrix–vector kernel at m = 1, would change them). That is what lets the solvers batch
/// per-window products — the l1-ball solver's Q columns, eq. (10)'s q for a group of pixels —
/// and still give results that do not depend on batching, threads or tiles. Why batch: A (the
/// dictionary, K × ν, 0.6 MB at K = 1024) is read from memory once per batch instead of once
/// per column; a column costs 11–14 µs in a batch of 8 against 28 µs alone with cold caches
/// (K = 1024, ν = 81, on the 2-core development machine).
/// An unaligned load of a GCC vector type V from T elements (the kernels below).
template <class V, class T>
inline V loadVector(const T* p) {
  V v;
  __builtin_memcpy(&v, p, sizeof v);
  return v;
}

// acc += x·y on 4-double vectors, fused where the target has FMA (then always, whatever the
// optimisation level or compiler); a macro, as a function taking AVX vectors by value changes the
// ABI of non-AVX builds (-Wpsabi).
#ifdef __FMA__
#define VITRAIL_MULTIPLY_ADD(acc, x, y) \
  (acc) = (decltype(acc))_mm256_fmadd_pd((__m256d)(x), (__m256d)(y), (__m256d)(acc))
#else
#define VITRAIL_MULTIPLY_ADD(acc, x, y) (acc) += (x) * (y)
#endif

inline void productColumns(const RowPanels& A, const double* B, std::ptrdiff_t ldb, std::ptrdiff_t m, double* C,
                           std::ptrdiff_t ldc) {
  // Eight 4-wide accumulators by name (an array of 32 doubles is kept on the stack by GCC).
  typedef double V4 __attribute__((vector_size(32)));
  const auto load = loadVector<V4, double>;
  constexpr int R = RowPanels::kRows;
  const std::ptrdiff_t depth = A.depth;
  // Rows past the watermark are zero whatever B is (B finite): written, not computed.
  for (std::ptrdiff_t j = 0; j < m; ++j)
    for (std::ptrdiff_t r = A.live; r < A.rows; ++r) C[j * ldc + r] = 0.0;
  for (std::ptrdiff_t r0 = 0; r0 < A.live; r0 += R) {
    const double* panel = A.data.data() + r0 * depth;
    const int rowsHere = int(std::min<std::ptrdiff_t>(R, A.rows - r0));
    for (std::ptrdiff_t j = 0; j < m; ++j) {
      const double* b = B + j * ldb;
      V4 c0 = {}, c1 = {}, c2 = {}, c3 = {}, c4 = {}, c5 = {}, c6 = {}, c7 = {};
      for (std::ptrdiff_t i = 0; i < depth; ++i) {
        const double* a = panel + i * R;
        const V4 bi = {b[i], b[i], b[i], b[i]};
        VITRAIL_MULTIPLY_ADD(c0, bi, load(a));
        VITRAIL_MULTIPLY_ADD(c1, bi, load(a + 4));
        VITRAIL_MULTIPLY_ADD(c2, bi, load(a + 8));
        VITRAIL_MULTIPLY_ADD(c3, bi, load(a + 12));
        VITRAIL_MULTIPLY_ADD(c4, bi, load(a + 16));
        VITRAIL_MULTIPLY_ADD(c5, bi, load(a + 20));
        VITRAIL_MULTIPLY_ADD(c6, bi, load(a + 24));
        VITRAIL_MULTIPLY_ADD(c7, bi, load(a + 28));
      }
      double* c = C + j * ldc + r0;
      if (rowsHere == R) {
        __builtin_memcpy(c, &c0, 32), __builtin_memcpy(c + 4, &c1, 32), __builtin_memcpy(c + 8, &c2, 32);
        __builtin_memcpy(c + 12, &c3, 32), __builtin_memcpy(c + 16, &c4, 32), __builtin_memcpy(c + 20, &c5, 32);
        __builtin_memcpy(c + 24, &c6, 32), __builtin_memcpy(c + 28, &c7, 32);
      } else {
        // The padded panel: same arithmetic (its extra rows are zeros), only the live rows kept.
        double tmp[R];
        __builtin_memcpy(tmp, &c0, 32), __builtin_memcpy(tmp + 4, &c1, 32), __builtin_memcpy(tmp + 8, &c2, 32);
        __builtin_memcpy(tmp + 12, &c3, 32), __builtin_memcpy(tmp + 16, &c4, 32), __builtin_memcpy(tmp + 20, &c5, 32);
        __builtin_memcpy(tmp + 24, &c6, 32), __builtin_memcpy(tmp + 28, &c7, 32);
        for (int r = 0; r < rowsHere; ++r) c[r] = tmp[r];
      }
    }
  }
}

/// One row of `productColumns(A, b, ...)`'s result from that row of A stored contiguously
/// (`depth` values), with the same arithmetic (the same products summed in the same order, one
/// lane's chain): the same bits, without the panels' 32-row stride. Both say their fused
/// multiply–adds explicitly where the target has them (`VITRAIL_MULTIPLY_ADD`): left to the compiler, a
/// vector loop is contracted at -O2 but not at -O1, and a contiguous scalar reduction is not at
/// all (GCC vectorises its products and adds them in order).
inline double productRow(const double* row, std::ptrdiff_t depth, const double* b) {
  double acc = 0.0;
#ifdef __FMA__
  for (std::ptrdiff_t i = 0; i < depth; ++i) acc = __builtin_fma(b[i], row[i], acc);
#else
  for (std::ptrdiff_t i = 0; i < depth; ++i) acc += b[i] * row[i];
#endif
  return acc;
}

/// A float copy of a matrix for `screenProducts`, in the panels of `RowPanels` (32 rows each,
/// padded), with each row's l1 norm for the error bound. Half the bytes of the double panels: a
/// K = 1024, ν = 81 design (332 KB) stays in a core's L2 cache, where the double one (664 KB)
/// streams from L3 at every product.
struct RowPanelsF {
  static constexpr int kRows = 32;
  std::ptrdiff_t rows = 0, depth = 0;
  std::vector<float> data;
  std::vector<double> rowL1;  ///< Σ_i |A(r, i)| of the double matrix
  void assign(const double* A, std::ptrdiff_t rows_, std::ptrdiff_t depth_, std::ptrdiff_t lda) {
    rows = rows_;
    depth = depth_;
    const std::ptrdiff_t panels = (rows + kRows - 1) / kRows;
    data.assign(std::size_t(panels * kRows * depth), 0.f);
    rowL1.assign(std::size_t(rows), 0.0);
    for (std::ptrdiff_t p = 0; p < panels; ++p)
      for (std::ptrdiff_t i = 0; i < depth; ++i)
        for (int r = 0; r < kRows && p * kRows + r < rows; ++r) {
          const double a = A[i * lda + p * kRows + r];
          data[std::size_t((p * depth + i) * kRows + r)] = float(a);
          rowL1[std::size_t(p * kRows + r)] += std::abs(a);
        }
  }
  /// |c_r − (A b)_r| ≤ errorScale · rowL1[r] · max_i |b_i| for c = `screenProducts`' float result
  /// (A and b rounded to float, depth float products summed: (depth + 2) units of float rounding,
  /// doubled for margin), plus `kAbsoluteError` for the subnormal range.
  double errorScale() const { return 2.0 * double(depth + 2) * 0x1p-24; }
  static constexpr double kAbsoluteError = 1e-30;
};

/// c = A b in float for a screen whose error `RowPanelsF::errorScale` bounds, b the double
/// vector rounded to float (by the caller, into its own buffer). Rows past `rows` are not written.
inline void screenProducts(const RowPanelsF& A, const float* bv, float* c) {
  typedef float V8 __attribute__((vector_size(32)));
  const auto load = loadVector<V8, float>;
  constexpr int R = RowPanelsF::kRows;
  const std::ptrdiff_t depth = A.depth;
  for (std::ptrdiff_t r0 = 0; r0 < A.rows; r0 += R) {
    const float* panel = A.data.data() + r0 * depth;
    V8 c0 = {}, c1 = {}, c2 = {}, c3 = {};
    for (std::ptrdiff_t i = 0; i < depth; ++i) {
      const float* a = panel + i * R;
      const float x = bv[i];
      const V8 bi = {x, x, x, x, x, x, x, x};
      c0 += bi * load(a);
      c1 += bi * load(a + 8);
      c2 += bi * load(a + 16);
      c3 += bi * load(a + 24);
    }
    float tmp[R];
    __builtin_memcpy(tmp, &c0, 32), __builtin_memcpy(tmp + 8, &c1, 32), __builtin_memcpy(tmp + 16, &c2, 32);
    __builtin_memcpy(tmp + 24, &c3, 32);
    const int rowsHere = int(std::min<std::ptrdiff_t>(R, A.rows - r0));
    for (int r = 0; r < rowsHere; ++r) c[r0 + r] = tmp[r];
  }
}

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
