// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief In-place kernel of the l1-ball solver (`l1ball.h`): the Euclidean projection onto the
/// capped simplex. (Its Cholesky updates are the shared ones of `cholesky_update.h`.)
/// Nothing here allocates, so the per-pixel solves that use it allocate nothing either.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <functional>

namespace vitrail::detail {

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
