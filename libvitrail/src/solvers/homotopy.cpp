// SPDX-License-Identifier: Apache-2.0
#include "vitrail/solvers/homotopy.h"

#include <algorithm>
#include <cmath>
#include <limits>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

#include "vitrail/model/error.h"
#include "vitrail/solvers/cholesky_update.h"
#include "vitrail/solvers/dense.h"

namespace vitrail {

HomotopySolver& HomotopySolver::compute(const Eigen::Ref<const Eigen::MatrixXd>& gram) {
  require(gram.rows() == gram.cols(), "HomotopySolver: Gram matrix must be square, got ", gram.rows(), "x",
          gram.cols());
  own_ = gram;
  shared_ = nullptr;
  return prepare();
}

HomotopySolver& HomotopySolver::computeShared(const Eigen::MatrixXd& gram) {
  require(gram.rows() == gram.cols(), "HomotopySolver: Gram matrix must be square, got ", gram.rows(), "x",
          gram.cols());
  shared_ = &gram;
  own_.resize(0, 0);
  return prepare();
}

HomotopySolver& HomotopySolver::prepare() {
  const Eigen::MatrixXd& gram_ = gram();
  const int K = int(gram_.rows());
  c_.resize(K);
  a_.resize(K);
  state_.assign(K, 0);
  skippedList_.assign(K, 0);
  zeroAtoms_.clear();
  for (int j = 0; j < K; ++j)
    if (!(gram_(j, j) > 0)) zeroAtoms_.push_back(j);
  const int want = maxNonZeros_ > 0 ? std::min(K, maxNonZeros_) : K;
  if (want != capacity_ || chol_.size() != std::size_t(want) * want) reserve(want);
  active_ = 0;
  return *this;
}

HomotopySolver& HomotopySolver::setMaxNonZeros(int n) {
  require(n >= 0, "HomotopySolver: max non-zeros must be >= 0 (0 = unlimited), got ", n);
  maxNonZeros_ = n;
  const int K = size();
  if (K > 0) {
    const int want = n > 0 ? std::min(K, n) : K;
    if (want > capacity_) reserve(want);
  }
  return *this;
}

void HomotopySolver::reserve(int capacity) {
  capacity_ = capacity;
  chol_.assign(std::size_t(capacity) * capacity, 0.0);
  w_.assign(capacity, 0.0);
  alpha_.assign(capacity, 0.0);
  tmp_.assign(capacity, 0.0);
  act_.assign(capacity, 0);
  active_ = 0;
}

void HomotopySolver::removeActive(int pos) {
  dense::choleskyRemove(chol_.data(), active_, capacity_, pos);
  for (int i = pos; i + 1 < active_; ++i) {
    act_[i] = act_[i + 1];
    alpha_[i] = alpha_[i + 1];
  }
  --active_;
}

double HomotopySolver::joinStep(double lambda, int* which) const {
  // min_j max(0, (λ − c_j)/(1 − a_j)) over the j with 1 − a_j > 0, and its argmin: the hot loop of
  // the path. Explicit AVX2 where available (GCC does not if-convert it by itself).
  const int K = size();
  const double *a = a_.data(), *c = c_.data();
  constexpr double inf = std::numeric_limits<double>::infinity(), tiny = 1e-14;
  double best = inf;
  int arg = -1, j = 0;
#if defined(__AVX2__)
  const __m256d one = _mm256_set1_pd(1.0), vtiny = _mm256_set1_pd(tiny), vlam = _mm256_set1_pd(lambda),
                zero = _mm256_setzero_pd(), vinf = _mm256_set1_pd(inf), four = _mm256_set1_pd(4.0);
  __m256d vbest = vinf, vidx = _mm256_setzero_pd(), vj = _mm256_set_pd(3, 2, 1, 0);
  for (; j + 4 <= K; j += 4) {
    const __m256d den = _mm256_sub_pd(one, _mm256_loadu_pd(a + j));
    const __m256d step = _mm256_max_pd(_mm256_div_pd(_mm256_sub_pd(vlam, _mm256_loadu_pd(c + j)), den), zero);
    const __m256d v = _mm256_blendv_pd(vinf, step, _mm256_cmp_pd(den, vtiny, _CMP_GT_OQ));
    const __m256d better = _mm256_cmp_pd(v, vbest, _CMP_LT_OQ);
    vbest = _mm256_blendv_pd(vbest, v, better);
    vidx = _mm256_blendv_pd(vidx, vj, better);
    vj = _mm256_add_pd(vj, four);
  }
  alignas(32) double lanes[4], idx[4];
  _mm256_store_pd(lanes, vbest);
  _mm256_store_pd(idx, vidx);
  for (int l = 0; l < 4; ++l)
    if (lanes[l] < best || (lanes[l] == best && lanes[l] < inf && int(idx[l]) < arg))
      best = lanes[l], arg = int(idx[l]);
#endif
  for (; j < K; ++j) {
    const double den = 1.0 - a[j];
    if (!(den > tiny)) continue;
    const double v = std::max(0.0, (lambda - c[j]) / den);
    if (v < best) best = v, arg = j;
  }
  *which = arg;
  return best;
}

void HomotopySolver::directionCorrelations(int k) {
  // a = Q[:, A] w, four columns per pass over a (it is the solver's main memory traffic).
  const Eigen::MatrixXd& gram_ = gram();
  const int K = size();
  double* a = a_.data();
  int i = 0;
  if (k >= 4) {
    const double *q0 = &gram_(0, act_[0]), *q1 = &gram_(0, act_[1]), *q2 = &gram_(0, act_[2]), *q3 = &gram_(0, act_[3]);
    const double w0 = w_[0], w1 = w_[1], w2 = w_[2], w3 = w_[3];
    for (int j = 0; j < K; ++j) a[j] = w0 * q0[j] + w1 * q1[j] + w2 * q2[j] + w3 * q3[j];
    i = 4;
  } else {
    std::fill(a, a + K, 0.0);
  }
  for (; i + 4 <= k; i += 4) {
    const double *q0 = &gram_(0, act_[i]), *q1 = &gram_(0, act_[i + 1]), *q2 = &gram_(0, act_[i + 2]),
                 *q3 = &gram_(0, act_[i + 3]);
    const double w0 = w_[i], w1 = w_[i + 1], w2 = w_[i + 2], w3 = w_[i + 3];
    for (int j = 0; j < K; ++j) a[j] += w0 * q0[j] + w1 * q1[j] + w2 * q2[j] + w3 * q3[j];
  }
  for (; i < k; ++i) {
    const double* q0 = &gram_(0, act_[i]);
    const double w0 = w_[i];
    for (int j = 0; j < K; ++j) a[j] += w0 * q0[j];
  }
}

SolverInfo HomotopySolver::solve(const Eigen::Ref<const Eigen::VectorXd>& q, double bb,
                                 Eigen::Ref<Eigen::VectorXd> x) {
  const SolverInfo info = solve(q, bb);
  x.setZero();
  for (int i = 0; i < active_; ++i) x[act_[i]] = alpha_[i];
  return info;
}

SolverInfo HomotopySolver::solve(const Eigen::Ref<const Eigen::VectorXd>& q, double bb) {
  const Eigen::MatrixXd& gram_ = gram();
  const int K = size();
  require(q.size() == K, "HomotopySolver::solve: q has length ", q.size(), ", expected ", K);
  info_ = SolverInfo::Success;
  steps_ = 0;
  skipped_ = 0;
  active_ = 0;
  if (!q.allFinite() || !std::isfinite(bb)) {
    info_ = SolverInfo::InvalidInput;
    stop_ = Stop::Zero;
    lambda_ = 0;
    residual_ = std::numeric_limits<double>::quiet_NaN();
    return info_;
  }
  std::fill(state_.begin(), state_.end(), char(0));
  c_ = q;
  // λ₀ = the largest correlation; atoms with a zero (or broken) diagonal can never join.
  for (int j : zeroAtoms_) {
    state_[j] = 2;
    skippedList_[skipped_++] = j;
  }
  double lambda = -std::numeric_limits<double>::infinity();
  int j0 = -1;
  for (int j = 0; j < K; ++j)
    if (c_[j] > lambda && !state_[j]) lambda = c_[j], j0 = j;
  const double eps2 = epsilon_ * epsilon_;
  double r2 = bb;
  if (j0 < 0 || lambda <= 0 || lambda <= lambdaMin_ || (epsilon_ > 0 && r2 <= eps2)) {
    lambda_ = std::max({j0 < 0 ? 0.0 : lambda, lambdaMin_, 0.0});
    residual_ = std::sqrt(std::max(bb, 0.0));
    stop_ = Stop::Zero;
    return info_;
  }

  const int lda = capacity_;
  double* L = chol_.data();
  const int maxSteps = maxSteps_ > 0 ? maxSteps_ : 4 * capacity_ + 16;
  L[0] = std::sqrt(gram_(j0, j0));
  act_[0] = j0;
  alpha_[0] = 0;
  state_[j0] = 1;
  active_ = 1;
  int justDropped = -1;

  for (;;) {
    const int k = active_;
    // Equiangular direction on the active set: w = Q_AA⁻¹ 1 keeps every active correlation equal to λ.
    for (int i = 0; i < k; ++i) w_[i] = 1.0;
    dense::choleskySolveInPlace(L, k, lda, w_.data());
    double S = 0;
    for (int i = 0; i < k; ++i) S += w_[i];
    if (!(S > 0) || !std::isfinite(S)) {
      info_ = SolverInfo::NumericalIssue;
      stop_ = Stop::PathEnd;
      break;
    }
    directionCorrelations(k);

    // The step γ (λ → λ − γ) to the nearest event.
    enum class Event { Floor, Drop, Join, Epsilon } event = Event::Floor;
    double gamma = lambda - lambdaMin_;
    int which = -1;
    for (int i = 0; i < k; ++i)
      if (w_[i] < 0) {
        const double g = -alpha_[i] / w_[i];
        if (g < gamma) gamma = g, event = Event::Drop, which = i;
      }
    {
      // Positive Lasso: only a correlation rising to +λ joins, when c_j − γ a_j = λ − γ. Atoms that
      // cannot join get a_j = 2 (a falling correlation), so the scan is branch-free and vectorises.
      for (int i = 0; i < k; ++i) a_[act_[i]] = 2.0;
      for (int i = 0; i < skipped_; ++i) a_[skippedList_[i]] = 2.0;
      const double aDropped = justDropped >= 0 ? a_[justDropped] : 0.0;
      if (justDropped >= 0) a_[justDropped] = 2.0;
      int j = -1;
      const double g = joinStep(lambda, &j);
      if (g < gamma) gamma = g, event = Event::Join, which = j;
      if (justDropped >= 0) a_[justDropped] = aDropped;  // it stays in play: its correlation must move right
    }
    if (epsilon_ > 0) {
      // Along the segment r²(γ) = r² − γ S (2λ − γ) (since c_A = λ and w'Q_AA w = S): solve r²(γ) = ε².
      const double need = (r2 - eps2) / S;
      const double disc = lambda * lambda - need;
      if (disc >= 0) {
        const double g = std::max(0.0, need / (lambda + std::sqrt(disc)));  // = λ − √disc, without cancellation
        if (g <= gamma) gamma = g, event = Event::Epsilon;
      }
    }

    for (int i = 0; i < k; ++i) alpha_[i] += gamma * w_[i];
    c_.noalias() -= gamma * a_;  // entries poisoned above are active (reset below) or skipped for good
    r2 -= gamma * S * (2 * lambda - gamma);
    lambda -= gamma;
    for (int i = 0; i < k; ++i) c_[act_[i]] = lambda;  // exact by construction; stops drift
    justDropped = -1;

    bool done = false;
    switch (event) {
      case Event::Floor:
        stop_ = lambdaMin_ > 0 ? Stop::Lambda : Stop::PathEnd;
        done = true;
        break;
      case Event::Epsilon:
        stop_ = Stop::Epsilon;
        done = true;
        break;
      case Event::Drop: {
        const int j = act_[which];
        removeActive(which);
        state_[j] = 0;
        justDropped = j;
        ++steps_;
        if (active_ == 0) {  // cannot happen in exact arithmetic (one active atom never drops)
          info_ = SolverInfo::NumericalIssue;
          stop_ = Stop::PathEnd;
          done = true;
        }
        break;
      }
      case Event::Join:
        if ((maxNonZeros_ > 0 && k >= maxNonZeros_) || k >= capacity_) {
          stop_ = Stop::MaxNonZeros;
          done = true;
          break;
        }
        for (int i = 0; i < k; ++i) tmp_[i] = gram_(act_[i], which);
        if (dense::choleskyAppend(L, k, lda, tmp_.data(), gram_(which, which))) {
          act_[k] = which;
          alpha_[k] = 0;
          state_[which] = 1;
          ++active_;
        } else {
          state_[which] = 2;  // dependent on the active atoms: it cannot lower the residual further
          skippedList_[skipped_++] = which;
        }
        ++steps_;
        break;
    }
    if (done) break;
    if (steps_ >= maxSteps) {
      info_ = SolverInfo::NoConvergence;
      stop_ = Stop::MaxSteps;
      break;
    }
  }

  // Coefficients reach 0 only through a drop; clip rounding, and recompute the residual exactly:
  // ||b − αD||² = ||b||² − 2 q'α + α'Qα.
  double qa = 0, aqa = 0;
  for (int i = 0; i < active_; ++i) {
    alpha_[i] = std::max(0.0, alpha_[i]);
    qa += q[act_[i]] * alpha_[i];
    double row = 0;
    for (int l = 0; l < active_; ++l) row += gram_(act_[i], act_[l]) * alpha_[l];
    aqa += alpha_[i] * row;
  }
  lambda_ = std::max(0.0, lambda);
  residual_ = std::sqrt(std::max(0.0, bb - 2 * qa + aqa));
  return info_;
}

double HomotopySolver::kktViolation(const Eigen::Ref<const Eigen::VectorXd>& q) const {
  const Eigen::MatrixXd& gram_ = gram();
  Eigen::VectorXd c = q;
  for (int i = 0; i < active_; ++i) c.noalias() -= alpha_[i] * gram_.col(act_[i]);
  std::vector<char> on(size(), 0);
  for (int i = 0; i < active_; ++i) on[act_[i]] = 1;
  double worst = 0;
  for (int j = 0; j < size(); ++j)
    worst = std::max(worst, on[j] ? std::abs(c[j] - lambda_) : std::max(0.0, c[j] - lambda_));
  return worst / std::max({lambda_, q.lpNorm<Eigen::Infinity>(), 1e-300});
}

}  // namespace vitrail
