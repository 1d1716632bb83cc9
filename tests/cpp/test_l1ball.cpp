// The l1-ball solver of eqs. (10)-(12) (vitrail/solvers/l1ball.h): against an exhaustive
// oracle on small problems, KKT conditions and duality gap checked independently, edge cases
// (μ = 0, μ = ∞, q = 0, duplicated atoms, K > P, non-finite input), warm starts, the factored
// (lazy-column) mode, and that solve() allocates nothing.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <atomic>
#include <iomanip>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <random>
#include <vector>

#include "vitrail/model/error.h"
#include "vitrail/solvers/cholesky_update.h"
#include "vitrail/solvers/dense.h"
#include "vitrail/solvers/detail/l1ball_kernels.h"
#include "vitrail/solvers/l1ball.h"
#include "vitrail/solvers/nnls.h"
#include "alloc_counter.h"

using namespace vitrail;
using Eigen::MatrixXd;
using Eigen::VectorXd;

namespace {

using vitrail::test::AllocationCounter;

constexpr double kInf = std::numeric_limits<double>::infinity();

struct Problem {
  MatrixXd A;  // K × P (the paper's row convention: row k is atom k's response)
  MatrixXd Q;
  VectorXd q, y;
};

/// Random design: Gaussian, non-negative (dictionary-like), or "natural light" (positive
/// and nearly low rank, the ill-conditioned case of section VI-B).
Problem randomProblem(int K, int P, std::mt19937& rng, int kind) {
  std::normal_distribution<double> n01;
  std::uniform_real_distribution<double> u01;
  Problem p;
  p.A.resize(K, P);
  if (kind == 0) {
    for (int i = 0; i < K; ++i)
      for (int j = 0; j < P; ++j) p.A(i, j) = n01(rng);
  } else if (kind == 1) {
    for (int i = 0; i < K; ++i)
      for (int j = 0; j < P; ++j) p.A(i, j) = u01(rng);
  } else {
    const int r = std::max(1, std::min(3, P));
    MatrixXd U(K, r), V(r, P);
    for (int i = 0; i < K; ++i)
      for (int j = 0; j < r; ++j) U(i, j) = u01(rng);
    for (int i = 0; i < r; ++i)
      for (int j = 0; j < P; ++j) V(i, j) = 1.0 + 0.2 * u01(rng);
    p.A = U * V;
    for (int i = 0; i < K; ++i)
      for (int j = 0; j < P; ++j) p.A(i, j) += 1e-3 * u01(rng);
  }
  p.y.resize(P);
  for (int j = 0; j < P; ++j) p.y[j] = kind == 0 ? n01(rng) : u01(rng);
  p.Q = p.A * p.A.transpose();
  p.q = p.A * p.y;
  return p;
}

double objective(const MatrixXd& Q, const VectorXd& q, const VectorXd& a) { return 0.5 * a.dot(Q * a) - q.dot(a); }

/// Exact optimum of eq. (10)/(12) for small K by enumerating supports S and tight caps T:
/// each (S, T) is an equality-constrained QP solved through its KKT system; the best feasible
/// one is the optimum (a basic optimal point with an independent support always exists).
double exhaustive(const MatrixXd& Q, const VectorXd& q, const VectorXd& mu, int groups, VectorXd* best = nullptr) {
  const int K = int(q.size()), bs = K / groups;
  double fbest = 0;  // α = 0
  if (best) best->setZero(K);
  for (unsigned S = 1; S < (1u << K); ++S) {
    std::vector<int> idx;
    for (int k = 0; k < K; ++k)
      if (S >> k & 1) idx.push_back(k);
    const int s = int(idx.size());
    std::vector<int> touched;
    for (int g = 0; g < groups; ++g)
      for (int k : idx)
        if (k / bs == g) {
          touched.push_back(g);
          break;
        }
    for (unsigned T = 0; T < (1u << touched.size()); ++T) {
      std::vector<int> caps;
      bool ok = true;
      for (std::size_t t = 0; t < touched.size(); ++t)
        if (T >> t & 1) {
          if (!std::isfinite(mu[touched[t]])) ok = false;
          caps.push_back(touched[t]);
        }
      if (!ok) continue;
      const int m = int(caps.size());
      MatrixXd M = MatrixXd::Zero(s + m, s + m);
      VectorXd r = VectorXd::Zero(s + m);
      for (int i = 0; i < s; ++i) {
        for (int j = 0; j < s; ++j) M(i, j) = Q(idx[i], idx[j]);
        r[i] = q[idx[i]];
        for (int c = 0; c < m; ++c)
          if (idx[i] / bs == caps[c]) M(i, s + c) = M(s + c, i) = 1;
      }
      for (int c = 0; c < m; ++c) r[s + c] = mu[caps[c]];
      Eigen::FullPivLU<MatrixXd> lu(M);
      lu.setThreshold(1e-10);
      if (lu.rank() < s + m) continue;
      const VectorXd z = lu.solve(r);
      VectorXd a = VectorXd::Zero(K);
      for (int i = 0; i < s; ++i) a[idx[i]] = z[i];
      if (a.minCoeff() < -1e-12) continue;
      a = a.cwiseMax(0.0);
      bool feasible = true;
      for (int g = 0; g < groups; ++g)
        if (a.segment(g * bs, bs).sum() > mu[g] * (1 + 1e-12) + 1e-14) feasible = false;
      if (!feasible) continue;
      const double f = objective(Q, q, a);
      if (f < fbest) {
        fbest = f;
        if (best) *best = a;
      }
    }
  }
  return fbest;
}

/// KKT violation computed here, independently of the solver: the best multipliers θ_g ≥ 0.
double kktViolation(const MatrixXd& Q, const VectorXd& q, const VectorXd& mu, int groups, const VectorXd& a) {
  const int K = int(q.size()), bs = K / groups;
  const VectorXd g = Q * a - q;
  double worst = 0, maxDiag = 0;
  for (int k = 0; k < K; ++k)
    if (a[k] > 0) maxDiag = std::max(maxDiag, Q(k, k));
  for (int c = 0; c < groups; ++c) {
    const auto gc = g.segment(c * bs, bs);
    const auto ac = a.segment(c * bs, bs);
    double theta = 0;
    if (std::isfinite(mu[c]) && ac.sum() >= mu[c] * (1 - 1e-9)) {
      // θ that minimises the worst violation: scan the candidates −g_k.
      double bestTheta = 0, bestW = kInf;
      for (int k = 0; k <= bs; ++k) {
        const double th = k < bs ? std::max(0.0, -gc[k]) : 0.0;
        double w = 0;
        for (int i = 0; i < bs; ++i) w = std::max(w, ac[i] > 0 ? std::abs(gc[i] + th) : std::max(0.0, -gc[i] - th));
        if (w < bestW) bestW = w, bestTheta = th;
      }
      theta = bestTheta;
    }
    for (int i = 0; i < bs; ++i)
      worst = std::max(worst, ac[i] > 0 ? std::abs(gc[i] + theta) : std::max(0.0, -gc[i] - theta));
  }
  const double scale = std::max({q.lpNorm<Eigen::Infinity>(), maxDiag * a.lpNorm<Eigen::Infinity>(), 1e-300});
  return worst / scale;
}

void expectFeasible(const VectorXd& a, const VectorXd& mu, int groups) {
  const int bs = int(a.size()) / groups;
  ASSERT_TRUE(a.allFinite());
  EXPECT_GE(a.minCoeff(), 0.0);
  for (int c = 0; c < groups; ++c) {
    if (std::isfinite(mu[c])) {
      EXPECT_LE(a.segment(c * bs, bs).sum(), mu[c] * (1 + 1e-13)) << "group " << c;
    }
  }
}

VectorXd caps(int groups, double mu) { return VectorXd::Constant(groups, mu); }

// rows × cols uniform [0, 1) draws, row by row (the order the tests' seeds were chosen with).
MatrixXd uniformMatrix(int rows, int cols, std::mt19937& rng) {
  std::uniform_real_distribution<double> u01;
  MatrixXd m(rows, cols);
  for (int i = 0; i < rows; ++i)
    for (int j = 0; j < cols; ++j) m(i, j) = u01(rng);
  return m;
}

}  // namespace

// ---------------------------------------------------------------------------------------------

TEST(L1Ball, MatchesExhaustiveOracle) {
  std::mt19937 rng(11);
  std::uniform_int_distribution<int> kd(1, 9), pd(1, 12), kind(0, 2);
  std::uniform_real_distribution<double> mud(0.01, 4.0);
  L1BallSolver s;
  for (int t = 0; t < 300; ++t) {
    const int K = kd(rng), P = pd(rng);
    const Problem p = randomProblem(K, P, rng, kind(rng));
    const double mu = t % 10 == 0 ? kInf : mud(rng);
    const VectorXd m = caps(1, mu);
    const double fstar = exhaustive(p.Q, p.q, m, 1);
    VectorXd a(K);
    s.compute(p.Q);
    ASSERT_EQ(s.solve(p.q, mu, a), SolverInfo::Success) << "trial " << t << " K=" << K << " P=" << P;
    expectFeasible(a, m, 1);
    const double f = objective(p.Q, p.q, a);
    const double tol = 1e-10 * std::max(1.0, std::abs(fstar));
    EXPECT_LE(f, fstar + tol) << "trial " << t;
    EXPECT_GE(f, fstar - tol) << "trial " << t;  // the oracle is exact
    EXPECT_NEAR(s.objectiveValue(), f, tol);
    EXPECT_LE(kktViolation(p.Q, p.q, m, 1, a), 1e-9) << "trial " << t;
    EXPECT_LE(s.kktViolation(), 1e-10);
  }
}

TEST(L1Ball, GroupCapsMatchExhaustiveOracle) {
  // Eq. (12): three (or two) blocks, one cap each; includes near-duplicate blocks (grey light).
  std::mt19937 rng(12);
  std::uniform_real_distribution<double> mud(0.02, 2.0), u01;
  L1BallSolver s;
  for (int t = 0; t < 150; ++t) {
    const int groups = t % 3 == 0 ? 2 : 3, bs = groups == 2 ? 4 : 3, K = groups * bs;
    const int P = 1 + int(u01(rng) * 10);
    Problem p = randomProblem(K, P, rng, t % 3);
    if (t % 4 == 0)  // nearly grey: block 1 and 2 responses almost equal to block 0's
      for (int c = 1; c < groups; ++c) p.A.middleRows(c * bs, bs) = p.A.topRows(bs) * (1 + 0.01 * c);
    p.Q = p.A * p.A.transpose();
    p.q = p.A * p.y;
    VectorXd m(groups);
    for (int c = 0; c < groups; ++c) m[c] = t % 7 == 3 && c == 1 ? kInf : mud(rng);
    const double fstar = exhaustive(p.Q, p.q, m, groups);
    VectorXd a(K);
    s.compute(p.Q, groups);
    ASSERT_EQ(s.solve(p.q, m, a), SolverInfo::Success) << "trial " << t;
    expectFeasible(a, m, groups);
    const double f = objective(p.Q, p.q, a);
    const double tol = 1e-9 * std::max(1.0, std::abs(fstar));
    EXPECT_LE(f, fstar + tol) << "trial " << t;
    EXPECT_GE(f, fstar - tol) << "trial " << t;
    EXPECT_LE(kktViolation(p.Q, p.q, m, groups, a), 1e-9) << "trial " << t;
  }
}

TEST(L1Ball, KktAndDualityGapCertifiedWhenKExceedsP) {
  // The compressive regime (K > P, Q singular) and ill-conditioned natural light.
  std::mt19937 rng(13);
  L1BallSolver s;
  for (int t = 0; t < 40; ++t) {
    const int K = 64 + 24 * (t % 5), P = 5 + 7 * (t % 4);
    const Problem p = randomProblem(K, P, rng, t % 3);
    const VectorXd m = caps(1, 0.2 + 0.3 * (t % 6));
    VectorXd a(K);
    s.compute(p.Q);
    ASSERT_EQ(s.solve(p.q, m[0], a), SolverInfo::Success) << "trial " << t;
    expectFeasible(a, m, 1);
    EXPECT_LE(kktViolation(p.Q, p.q, m, 1, a), 1e-9) << "trial " << t;
    // Gap from its definition, g = Qα − q: gᵀα + μ max(0, max −g).
    const VectorXd g = p.Q * a - p.q;
    const double gap = g.dot(a) + m[0] * std::max(0.0, (-g).maxCoeff());
    const double scale = std::max(p.q.lpNorm<Eigen::Infinity>(), p.Q.diagonal().maxCoeff() * a.lpNorm<Eigen::Infinity>());
    EXPECT_LE(gap, 1e-9 * scale * m[0]) << "trial " << t;
    EXPECT_NEAR(s.dualityGap(), std::max(0.0, gap), 1e-12 * scale * m[0]);
    EXPECT_LE(s.relativeGap(), 1e-9);
    EXPECT_LE(s.nonZeros(), P + 1);  // a basic solution: rank Q plus the cap
  }
}

TEST(L1Ball, NumericallyRankDeficientAndBadlyScaled) {
  // Regressions of a stress test: Q numerically rank 1 (rank-1 design plus 1e-9 noise, where
  // joining columns are dependent and dropping a cap leaves a singular subproblem), and
  // designs scaled by 1e-6..1e6 (a cap multiplier that dwarfs Q). Warm and cold starts.
  std::mt19937 rng(31);
  std::uniform_real_distribution<double> u01;
  L1BallSolver s;
  for (int t = 0; t < 200; ++t) {
    const int groups = 1 + t % 3, bs = 2 + t % 3, K = groups * bs, P = 1 + t % 9;
    Problem p;
    p.A.resize(K, P);
    p.y.resize(P);
    VectorXd u(K), v(P);
    for (int i = 0; i < K; ++i) u[i] = u01(rng);
    for (int j = 0; j < P; ++j) v[j] = u01(rng), p.y[j] = u01(rng);
    const double scale = std::pow(10.0, double(int(t % 13) - 6));
    for (int i = 0; i < K; ++i)
      for (int j = 0; j < P; ++j) p.A(i, j) = t % 2 ? u[i] * v[j] + 1e-9 * u01(rng) : scale * u01(rng);
    p.Q = p.A * p.A.transpose();
    p.q = p.A * p.y;
    VectorXd m(groups);
    for (int c = 0; c < groups; ++c) m[c] = (0.01 + 3 * u01(rng)) * std::pow(10.0, double(int(t % 5) - 2));
    const double fstar = exhaustive(p.Q, p.q, m, groups);
    s.compute(p.Q, groups);
    for (int warm = 0; warm < 2; ++warm) {
      VectorXd a(K);
      for (int k = 0; k < K; ++k) a[k] = u01(rng);
      ASSERT_EQ(s.solve(p.q, m, a, warm == 1), SolverInfo::Success) << "trial " << t << " warm " << warm;
      expectFeasible(a, m, groups);
      EXPECT_FALSE(s.usedFallback());
      // At cond(Q) ~ 1e18 the KKT tolerance is what double precision allows; the certificate
      // must still hold: f − f* ≤ gap, and the gap is small on the problem's scale.
      const double f = objective(p.Q, p.q, a);
      EXPECT_LE(f - fstar, s.dualityGap() + 1e-12 * std::abs(fstar))
          << "trial " << t << std::setprecision(17) << " f " << f << " f* " << fstar << " gap " << s.dualityGap();
      EXPECT_LE(f, fstar + 1e-7 * std::max(std::abs(fstar), 1e-300)) << "trial " << t;
      EXPECT_LE(s.relativeGap(), 1e-9) << "trial " << t;
    }
  }
}

TEST(L1Ball, ZeroCapGivesZero) {
  std::mt19937 rng(14);
  const Problem p = randomProblem(12, 6, rng, 1);
  L1BallSolver s(p.Q);
  VectorXd a = VectorXd::Ones(12);
  EXPECT_EQ(s.solve(p.q, 0.0, a, true), SolverInfo::Success);
  EXPECT_EQ(a, VectorXd::Zero(12));
  // One zero cap among three blocks: that block stays zero, the others are solved.
  s.compute(p.Q, 3);
  VectorXd m(3);
  m << 1.0, 0.0, 0.5;
  EXPECT_EQ(s.solve(p.q, m, a), SolverInfo::Success);
  EXPECT_EQ(a.segment(4, 4), VectorXd::Zero(4));
  EXPECT_NEAR(objective(p.Q, p.q, a), exhaustive(p.Q, p.q, m, 3), 1e-10);
}

TEST(L1Ball, InfiniteCapIsNnls) {
  std::mt19937 rng(15);
  for (int t = 0; t < 20; ++t) {
    const int K = 10 + 5 * (t % 4), P = t % 2 ? K + 5 : K / 2;  // over- and under-determined
    const Problem p = randomProblem(K, P, rng, t % 3);
    L1BallSolver s(p.Q);
    VectorXd a(K), x = VectorXd::Zero(K);
    ASSERT_EQ(s.solve(p.q, kInf, a), SolverInfo::Success);
    NnlsSolver nnls(p.Q);
    nnls.setPrimalDual(P > K);
    nnls.solve(p.q, x);
    const double fa = objective(p.Q, p.q, a), fx = objective(p.Q, p.q, x);
    EXPECT_NEAR(fa, fx, 1e-9 * std::max(1.0, std::abs(fx))) << "trial " << t;
    EXPECT_LE(kktViolation(p.Q, p.q, caps(1, kInf), 1, a), 1e-9);
    // A cap above the NNLS solution's mass does not bind.
    VectorXd b(K);
    ASSERT_EQ(s.solve(p.q, 2 * a.sum() + 1, b), SolverInfo::Success);
    EXPECT_NEAR(objective(p.Q, p.q, b), fa, 1e-9 * std::max(1.0, std::abs(fa)));
    EXPECT_EQ(s.capMultipliers()[0], 0.0);
  }
}

TEST(L1Ball, ZeroRightHandSideGivesZero) {
  std::mt19937 rng(16);
  const Problem p = randomProblem(20, 8, rng, 0);
  L1BallSolver s(p.Q);
  VectorXd a = VectorXd::Constant(20, 0.3);
  EXPECT_EQ(s.solve(VectorXd::Zero(20), 1.0, a, true), SolverInfo::Success);
  EXPECT_EQ(a, VectorXd::Zero(20));
  EXPECT_EQ(s.dualityGap(), 0.0);
  // q ≤ 0 everywhere with non-negative Q: zero is optimal too.
  const Problem r = randomProblem(20, 8, rng, 1);
  EXPECT_EQ(s.compute(r.Q).solve(-r.q, 1.0, a), SolverInfo::Success);
  EXPECT_EQ(a, VectorXd::Zero(20));
}

TEST(L1Ball, NonFiniteInputIsInvalidInput) {
  std::mt19937 rng(17);
  Problem p = randomProblem(10, 5, rng, 1);
  L1BallSolver s(p.Q);
  VectorXd a = VectorXd::Ones(10), q = p.q;
  q[3] = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(s.solve(q, 1.0, a), SolverInfo::InvalidInput);
  EXPECT_EQ(a, VectorXd::Zero(10));
  a.setOnes();
  EXPECT_EQ(s.solve(p.q, std::numeric_limits<double>::quiet_NaN(), a), SolverInfo::InvalidInput);
  EXPECT_EQ(a, VectorXd::Zero(10));
  EXPECT_EQ(s.solvePenalized(p.q, kInf, a), SolverInfo::InvalidInput);
  p.Q(2, 4) = kInf;
  s.compute(p.Q);
  a.setOnes();
  EXPECT_EQ(s.solve(p.q, 1.0, a), SolverInfo::InvalidInput);
  EXPECT_EQ(a, VectorXd::Zero(10));
  EXPECT_EQ(s.info(), SolverInfo::InvalidInput);
  // Factored mode: a non-finite window Gram.
  MatrixXd D = MatrixXd::Random(6, 4).cwiseAbs(), G = MatrixXd::Identity(4, 4);
  G(1, 1) = std::numeric_limits<double>::quiet_NaN();
  s.setDictionary(D).computeWindow(G);
  VectorXd b = VectorXd::Ones(6);
  EXPECT_EQ(s.solve(VectorXd::Ones(6), 1.0, b), SolverInfo::InvalidInput);
  EXPECT_EQ(b, VectorXd::Zero(6));
  // A non-finite start is ignored (cold start), not an error.
  const Problem r = randomProblem(10, 5, rng, 1);
  s.compute(r.Q);
  a.setConstant(std::numeric_limits<double>::quiet_NaN());
  EXPECT_EQ(s.solve(r.q, 1.0, a, true), SolverInfo::Success);
}

TEST(L1Ball, MisuseThrows) {
  L1BallSolver s;
  VectorXd a(4), q = VectorXd::Ones(4);
  EXPECT_THROW(s.solve(q, 1.0, a), InvalidArgument);  // no compute()
  EXPECT_THROW(s.compute(MatrixXd::Identity(4, 3)), InvalidArgument);
  EXPECT_THROW(s.compute(MatrixXd::Identity(4, 4), 3), InvalidArgument);
  EXPECT_THROW(s.compute(MatrixXd::Identity(4, 4), 0), InvalidArgument);
  s.compute(MatrixXd::Identity(4, 4), 2);
  VectorXd shortA(3);
  EXPECT_THROW(s.solve(q, 1.0, shortA), InvalidArgument);
  EXPECT_THROW(s.solve(VectorXd::Ones(5), 1.0, a), InvalidArgument);
  EXPECT_THROW(s.solve(q, -1.0, a), InvalidArgument);
  EXPECT_THROW(s.solve(q, VectorXd::Ones(3), a), InvalidArgument);
  EXPECT_THROW(s.solvePenalized(q, -0.5, a), InvalidArgument);
  EXPECT_THROW(s.computeWindow(MatrixXd::Identity(4, 4)), InvalidArgument);  // not factored
  s.setDictionary(MatrixXd::Ones(5, 3), 1);
  EXPECT_THROW(s.solve(VectorXd::Ones(5), 1.0, a), InvalidArgument);  // no window yet
  EXPECT_THROW(s.computeWindow(MatrixXd::Identity(4, 4)), InvalidArgument);
  EXPECT_THROW(s.setMaxSupport(-1), InvalidArgument);
}

TEST(L1Ball, DuplicatedAtoms) {
  // Each atom appears twice (and one three times): the Gram is singular in a way no ridge
  // hides. The optimum's value equals that of the deduplicated problem.
  std::mt19937 rng(18);
  for (int t = 0; t < 30; ++t) {
    const int K0 = 6, P = 4 + t % 6;
    const Problem p = randomProblem(K0, P, rng, t % 3);
    MatrixXd A(2 * K0 + 1, P);
    A << p.A, p.A, p.A.row(2);
    const MatrixXd Q = A * A.transpose();
    const VectorXd q = A * p.y;
    const double mu = 0.1 + 0.4 * (t % 5);
    L1BallSolver s(Q);
    VectorXd a(2 * K0 + 1);
    ASSERT_EQ(s.solve(q, mu, a), SolverInfo::Success) << "trial " << t;
    expectFeasible(a, caps(1, mu), 1);
    const double fstar = exhaustive(p.Q, p.q, caps(1, mu), 1);
    EXPECT_NEAR(objective(Q, q, a), fstar, 1e-10 * std::max(1.0, std::abs(fstar))) << "trial " << t;
    EXPECT_LE(kktViolation(Q, q, caps(1, mu), 1, a), 1e-9);
  }
}

TEST(L1Ball, WarmStartGivesTheSameAnswer) {
  std::mt19937 rng(19);
  std::uniform_real_distribution<double> u01;
  for (int t = 0; t < 30; ++t) {
    const int K = 40 + 10 * (t % 3), P = 12 + 6 * (t % 4);
    const Problem p = randomProblem(K, P, rng, t % 3);
    const double mu = 0.3 + 0.2 * (t % 4);
    L1BallSolver s(p.Q);
    VectorXd cold(K);
    ASSERT_EQ(s.solve(p.q, mu, cold), SolverInfo::Success);
    const int coldIters = s.iterations();
    const double f = objective(p.Q, p.q, cold), tol = 1e-10 * std::max(1.0, std::abs(f));
    // From the solution itself: one step to confirm.
    VectorXd a = cold;
    ASSERT_EQ(s.solve(p.q, mu, a, true), SolverInfo::Success);
    EXPECT_LE(s.iterations(), 2);
    EXPECT_NEAR(objective(p.Q, p.q, a), f, tol);
    // From a perturbed solution, an infeasible point, and a random dense point.
    std::vector<VectorXd> starts;
    VectorXd v = cold;
    for (int k = 0; k < K; ++k) v[k] = std::max(0.0, v[k] + 0.05 * (u01(rng) - 0.3));
    starts.push_back(v);
    starts.push_back(VectorXd::Constant(K, 3.0) - 6.0 * VectorXd::Unit(K, 1));
    VectorXd dense(K);
    for (int k = 0; k < K; ++k) dense[k] = u01(rng);
    starts.push_back(dense);
    for (const VectorXd& st : starts) {
      a = st;
      ASSERT_EQ(s.solve(p.q, mu, a, true), SolverInfo::Success) << "trial " << t;
      expectFeasible(a, caps(1, mu), 1);
      EXPECT_NEAR(objective(p.Q, p.q, a), f, tol) << "trial " << t;
      if (P >= K) {
        EXPECT_LE((a - cold).lpNorm<Eigen::Infinity>(), 1e-7);  // unique when Q is PD
      }
    }
    // A neighbour's code (a slightly different right-hand side) warm-starts in fewer steps.
    const VectorXd q2 = p.q + 0.01 * p.q.norm() / std::sqrt(double(K)) * VectorXd::Random(K);
    VectorXd b(K), c = cold;
    ASSERT_EQ(s.solve(q2, mu, b), SolverInfo::Success);
    const int coldNeighbour = s.iterations();
    ASSERT_EQ(s.solve(q2, mu, c, true), SolverInfo::Success);
    EXPECT_NEAR(objective(p.Q, q2, c), objective(p.Q, q2, b), 1e-10 * std::max(1.0, std::abs(objective(p.Q, q2, b))));
    EXPECT_LE(s.iterations(), coldNeighbour + 6);  // drops cost steps, but no full gradients
    (void)coldIters;
  }
}

TEST(L1Ball, RepeatedComputeAndSolve) {
  // One solver reused across sizes and groupings gives the same bits as fresh solvers.
  std::mt19937 rng(20);
  L1BallSolver reused;
  for (int t = 0; t < 12; ++t) {
    const int groups = 1 + t % 3, K = groups * (5 + 7 * (t % 4)), P = 3 + 5 * (t % 3);
    const Problem p = randomProblem(K, P, rng, t % 3);
    const VectorXd m = caps(groups, 0.7);
    VectorXd a(K), b(K);
    reused.compute(p.Q, groups);
    for (int rep = 0; rep < 3; ++rep) ASSERT_EQ(reused.solve(p.q, m, a), SolverInfo::Success);
    L1BallSolver fresh(p.Q, groups);
    ASSERT_EQ(fresh.solve(p.q, m, b), SolverInfo::Success);
    EXPECT_EQ(a, b) << "trial " << t;
    EXPECT_EQ(reused.iterations(), fresh.iterations());
  }
}

TEST(L1Ball, PenalizedFormKktAndEquivalence) {
  // min f + λΣα, α ≥ 0: g + λ ≥ 0 with equality on the support; and its solution solves the
  // capped problem with μ = ||α_λ||₁ (the two forms are the same path).
  std::mt19937 rng(21);
  for (int t = 0; t < 30; ++t) {
    const int K = 8 + 6 * (t % 5), P = 4 + 5 * (t % 4);
    const Problem p = randomProblem(K, P, rng, t % 3);
    const double lam = (0.05 + 0.1 * (t % 5)) * p.q.cwiseAbs().maxCoeff();
    L1BallSolver s(p.Q);
    VectorXd a(K);
    ASSERT_EQ(s.solvePenalized(p.q, lam, a), SolverInfo::Success) << "trial " << t;
    EXPECT_GE(a.minCoeff(), 0.0);
    const VectorXd g = p.Q * a - p.q + VectorXd::Constant(K, lam);
    const double scale = std::max(p.q.cwiseAbs().maxCoeff() + lam, p.Q.diagonal().maxCoeff() * a.maxCoeff());
    for (int k = 0; k < K; ++k) {
      if (a[k] > 0) {
        EXPECT_LE(std::abs(g[k]), 1e-9 * scale);
      } else {
        EXPECT_GE(g[k], -1e-9 * scale);
      }
    }
    EXPECT_NEAR(s.objectiveValue(), objective(p.Q, p.q, a) + lam * a.sum(), 1e-10 * std::max(1.0, scale));
    if (a.sum() > 0) {
      VectorXd b(K);
      ASSERT_EQ(s.solve(p.q, a.sum(), b), SolverInfo::Success);
      const double fa = objective(p.Q, p.q, a);
      EXPECT_NEAR(objective(p.Q, p.q, b), fa, 1e-9 * std::max(1.0, std::abs(fa))) << "trial " << t;
    }
  }
}

TEST(L1Ball, SolveColumnsIsOneSolvePerColumn) {
  // solveColumns (the Python l1ball_gram / nn_lasso_gram loop): the same bits as solving each
  // column with the same solver, cold, chained from the previous column, or from `start`.
  std::mt19937 rng(31);
  const Problem p = randomProblem(12, 8, rng, 1);
  MatrixXd q(12, 4);
  for (int j = 0; j < 4; ++j) q.col(j) = p.q * (1.0 + 0.1 * j);
  VectorXd mu(2);
  mu << 0.7, kInf;
  for (int mode = 0; mode < 3; ++mode) {
    const MatrixXd start = MatrixXd::Constant(12, 4, 0.05);
    L1BallSolver batch;
    batch.compute(p.Q, 2);
    const L1BallColumns got = solveColumns(batch, q, mu, 0.0, mode == 2 ? &start : nullptr, mode == 1);
    L1BallSolver one;
    one.compute(p.Q, 2);
    MatrixXd alpha = mode == 2 ? start : MatrixXd::Zero(12, 4);
    ASSERT_EQ(got.reports.size(), 4u);
    for (int j = 0; j < 4; ++j) {
      if (mode == 1 && j > 0) alpha.col(j) = alpha.col(j - 1);
      VectorXd a = alpha.col(j);
      const SolverInfo info = one.solve(q.col(j), mu, a, mode == 2 || (mode == 1 && j > 0));
      alpha.col(j) = a;
      EXPECT_EQ(got.reports[j].info, info);
      EXPECT_EQ(got.reports[j].iterations, one.iterations());
      EXPECT_EQ(got.reports[j].objective, one.objectiveValue());
      EXPECT_EQ(got.reports[j].dualityGap, one.dualityGap());
      EXPECT_EQ(got.reports[j].nonZeros, one.nonZeros());
      EXPECT_TRUE(got.theta.col(j) == one.capMultipliers());
    }
    EXPECT_TRUE(got.alpha == alpha) << "mode " << mode;
  }
  // No caps: the penalised form.
  L1BallSolver batch, one;
  batch.compute(p.Q);
  one.compute(p.Q);
  const L1BallColumns pen = solveColumns(batch, q, VectorXd(), 0.3);
  for (int j = 0; j < 4; ++j) {
    VectorXd a = VectorXd::Zero(12);
    one.solvePenalized(q.col(j), 0.3, a);
    EXPECT_TRUE(pen.alpha.col(j) == a);
  }
  EXPECT_THROW(solveColumns(batch, MatrixXd::Zero(11, 1), VectorXd()), InvalidArgument);
  EXPECT_THROW(solveColumns(batch, q, VectorXd::Constant(1, -1.0)), InvalidArgument);
  EXPECT_THROW(solveColumns(batch, q, VectorXd(), -1.0), InvalidArgument);
  // A NaN cap is the solver's to report (invalid input), not an exception.
  L1BallSolver capped;
  capped.compute(p.Q, 2);
  const L1BallColumns nan = solveColumns(capped, q, VectorXd::Constant(2, std::nan("")));
  EXPECT_EQ(nan.reports[0].info, SolverInfo::InvalidInput);
  L1BallSolver empty;
  EXPECT_THROW(solveColumns(empty, q, VectorXd()), InvalidArgument);
}

TEST(L1Ball, GramFormOfADesign) {
  std::mt19937 rng(32);
  std::normal_distribution<double> n01;
  MatrixXd A(9, 5), Y(9, 3);
  for (int i = 0; i < 9; ++i) {
    for (int k = 0; k < 5; ++k) A(i, k) = n01(rng);
    for (int j = 0; j < 3; ++j) Y(i, j) = n01(rng);
  }
  const GramForm g = gramForm(A, Y);
  EXPECT_LT((g.Q - A.transpose() * A).cwiseAbs().maxCoeff(), 1e-12);
  EXPECT_LT((g.q - A.transpose() * Y).cwiseAbs().maxCoeff(), 1e-12);
  EXPECT_THROW(gramForm(A, MatrixXd::Zero(8, 1)), InvalidArgument);
}

TEST(L1BallFactored, BitIdenticalToFactoredGram) {
  std::mt19937 rng(22);
  std::uniform_real_distribution<double> u01;
  for (int groups : {1, 3}) {
    const int Kd = 60, nu = 9, P = 7;
    const MatrixXd D = uniformMatrix(Kd, nu, rng), L = uniformMatrix(groups * nu, P, rng);
    const MatrixXd G = L * L.transpose();
    const MatrixXd Q = L1BallSolver::factoredGram(D, G, groups);
    L1BallSolver full(Q, groups), lazy;
    lazy.setDictionary(D, groups).computeWindow(G);
    for (int t = 0; t < 10; ++t) {
      // y from a sparse code, as in the recovery.
      VectorXd y(P);
      for (int j = 0; j < P; ++j) y[j] = u01(rng);
      const VectorXd q = [&] {
        MatrixXd A(groups * Kd, P);  // stacked design [D L^1; D L^2; ...]
        for (int c = 0; c < groups; ++c) A.middleRows(c * Kd, Kd) = D * L.middleRows(c * nu, nu);
        return VectorXd(A * y);
      }();
      const VectorXd m = caps(groups, 0.2 + 0.2 * t);
      VectorXd a(groups * Kd), b(groups * Kd);
      ASSERT_EQ(full.solve(q, m, a), SolverInfo::Success);
      ASSERT_EQ(lazy.solve(q, m, b), SolverInfo::Success);
      EXPECT_EQ(a, b) << "groups " << groups << " trial " << t;
      EXPECT_EQ(full.iterations(), lazy.iterations());
      EXPECT_EQ(full.kktViolation(), lazy.kktViolation());
      // And it agrees, to rounding, with Q evaluated any other way.
      L1BallSolver other(MatrixXd(Q.transpose()), groups);
      VectorXd c(groups * Kd);
      ASSERT_EQ(other.solve(q, m, c), SolverInfo::Success);
      EXPECT_NEAR(objective(Q, q, c), objective(Q, q, a), 1e-10 * std::max(1.0, std::abs(objective(Q, q, a))));
    }
    EXPECT_LE(lazy.columnsFormed(), 60 * groups);  // only the columns the supports touched
  }
}

TEST(L1BallFactored, GramBlockIsTheSupportsQ) {
  // What recover_sparse's pruning reads after a solve: Q over the solution's support, from the
  // column cache (and over variables never cached, formed on demand), symmetric, in both modes.
  std::mt19937 rng(23);
  for (int groups : {1, 3}) {
    const int Kd = 40, nu = 9, P = 12;
    const MatrixXd D = uniformMatrix(Kd, nu, rng), L = uniformMatrix(groups * nu, P, rng);
    const MatrixXd G = L * L.transpose();
    const MatrixXd Q = L1BallSolver::factoredGram(D, G, groups);
    L1BallSolver lazy, full(Q, groups);
    lazy.setDictionary(D, groups).computeWindow(G);
    VectorXd y = uniformMatrix(P, 1, rng);
    MatrixXd A(groups * Kd, P);
    for (int c = 0; c < groups; ++c) A.middleRows(c * Kd, Kd) = D * L.middleRows(c * nu, nu);
    const VectorXd q = A * y;
    VectorXd a(groups * Kd);
    ASSERT_EQ(lazy.solve(q, caps(groups, 0.5), a), SolverInfo::Success);
    std::vector<int> vars;
    for (int k = 0; k < groups * Kd; ++k)
      if (a[k] > 0) vars.push_back(k);
    vars.push_back(groups * Kd - 1);  // perhaps never cached
    vars.push_back(0);
    ASSERT_GE(vars.size(), 3u);
    MatrixXd block, blockFull;
    lazy.gramBlock(vars.data(), int(vars.size()), block);
    full.gramBlock(vars.data(), int(vars.size()), blockFull);
    ASSERT_EQ(block.rows(), std::int64_t(vars.size()));
    for (std::size_t i = 0; i < vars.size(); ++i)
      for (std::size_t j = 0; j < vars.size(); ++j) {
        EXPECT_NEAR(block(i, j), Q(vars[i], vars[j]), 1e-12 * Q.cwiseAbs().maxCoeff());
        EXPECT_EQ(block(i, j), block(j, i));
        EXPECT_NEAR(blockFull(i, j), Q(vars[i], vars[j]), 1e-12 * Q.cwiseAbs().maxCoeff());
      }
    const int bad = groups * Kd;
    EXPECT_THROW(lazy.gramBlock(&bad, 1, block), InvalidArgument);
  }
}

TEST(DenseKernels, ProductRowIsProductColumnsBitForBitAndTheScreenHoldsItsBound) {
  // The working set's check: a float screen whose bound must hold for every row (else an atom
  // with a negative reduced gradient could be skipped), then rows recomputed in double with the
  // bits of the full product. 70 rows: two full panels and a padded one; data over 1e±6.
  std::mt19937 rng(37);
  std::normal_distribution<double> n01;
  std::uniform_real_distribution<double> expo(-6, 6);
  const int rows = 70, depth = 81;
  MatrixXd A(rows, depth);
  for (int i = 0; i < rows; ++i)
    for (int j = 0; j < depth; ++j) A(i, j) = n01(rng) * std::pow(10.0, expo(rng) / 3);
  dense::RowPanels panels;
  panels.assign(A.data(), rows, depth, rows);
  const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> byRow = A;
  dense::RowPanelsF screen;
  screen.assign(A.data(), rows, depth, rows);
  for (int t = 0; t < 20; ++t) {
    VectorXd b(depth);
    for (int j = 0; j < depth; ++j) b[j] = n01(rng) * std::pow(10.0, expo(rng));
    VectorXd full(rows);
    dense::productColumns(panels, b.data(), depth, 1, full.data(), rows);
    std::vector<float> f(rows), bf(depth);
    for (int j = 0; j < depth; ++j) bf[j] = float(b[j]);
    dense::screenProducts(screen, bf.data(), f.data());
    const double bmax = b.cwiseAbs().maxCoeff();
    for (int r = 0; r < rows; ++r) {
      EXPECT_EQ(dense::productRow(byRow.row(r).data(), depth, b.data()), full[r]) << "row " << r;
      const double exact = A.row(r).dot(b);
      EXPECT_LE(std::abs(double(f[r]) - exact),
                screen.errorScale() * screen.rowL1[r] * bmax + dense::RowPanelsF::kAbsoluteError)
          << "row " << r;
    }
  }
  EXPECT_NEAR(screen.rowL1[3], A.row(3).cwiseAbs().sum(), 1e-12 * A.row(3).cwiseAbs().sum());
}

TEST(DenseKernels, ProductColumnsBitsDoNotDependOnTheBatch) {
  // A column formed alone, in a batch, or at another position of a batch: the same bits; and the
  // product itself agrees with Eigen's to rounding. 70 rows: two full panels and a padded one.
  std::mt19937 rng(31);
  std::normal_distribution<double> n01;
  const int rows = 70, depth = 17, m = 9;
  MatrixXd A(rows, depth), B(depth, m);
  for (int i = 0; i < rows; ++i)
    for (int j = 0; j < depth; ++j) A(i, j) = n01(rng);
  for (int i = 0; i < depth; ++i)
    for (int j = 0; j < m; ++j) B(i, j) = n01(rng);
  dense::RowPanels panels;
  panels.assign(A.data(), rows, depth, rows);
  EXPECT_EQ(panels.live, rows);
  MatrixXd batch(rows, m), alone(rows, 1), reversed(rows, m);
  dense::productColumns(panels, B.data(), depth, m, batch.data(), rows);
  const MatrixXd Brev = B.rowwise().reverse();
  dense::productColumns(panels, Brev.data(), depth, m, reversed.data(), rows);
  for (int j = 0; j < m; ++j) {
    dense::productColumns(panels, B.col(j).data(), depth, 1, alone.data(), rows);
    EXPECT_EQ(VectorXd(batch.col(j)), VectorXd(alone.col(0))) << "column " << j;
    EXPECT_EQ(VectorXd(batch.col(j)), VectorXd(reversed.col(m - 1 - j))) << "column " << j;
  }
  EXPECT_LT((batch - A * B).cwiseAbs().maxCoeff(), 1e-12 * (A.cwiseAbs() * B.cwiseAbs()).maxCoeff());
  // Zero rows past the watermark are written as zeros; a row set later moves the watermark.
  A.bottomRows(40).setZero();
  panels.assign(A.data(), rows, depth, rows);
  EXPECT_EQ(panels.live, 30);
  batch.setConstant(7.0);
  dense::productColumns(panels, B.data(), depth, m, batch.data(), rows);
  EXPECT_LT((batch - A * B).cwiseAbs().maxCoeff(), 1e-12 * (A.cwiseAbs() * B.cwiseAbs()).maxCoeff());
  EXPECT_EQ(batch.bottomRows(40).cwiseAbs().maxCoeff(), 0.0);
  VectorXd row(depth);
  for (int j = 0; j < depth; ++j) row[j] = n01(rng);
  panels.setRow(65, row.data());
  A.row(65) = row.transpose();
  EXPECT_EQ(panels.live, 66);
  dense::productColumns(panels, B.data(), depth, m, batch.data(), rows);
  EXPECT_LT((batch - A * B).cwiseAbs().maxCoeff(), 1e-12 * (A.cwiseAbs() * B.cwiseAbs()).maxCoeff());
}

TEST(L1BallFactored, ReplaceAtomMatchesAFreshDictionary) {
  // A working set grows by replacing zero atoms: the solver keeps its window and cached columns,
  // and must then solve the problem of the new dictionary (same optimum as a fresh solver, to
  // rounding), in both the per-channel and the coupled (3 groups) forms.
  std::mt19937 rng(32);
  std::uniform_real_distribution<double> u01;
  for (int groups : {1, 3}) {
    const int Kd = 48, nu = 16, P = 30;
    // Sparse atoms: half their cells zero.
    const MatrixXd full = uniformMatrix(Kd, nu, rng).cwiseProduct(
        uniformMatrix(Kd, nu, rng).unaryExpr([](double v) { return v < 0.5 ? 1.0 : 0.0; }));
    const MatrixXd L = uniformMatrix(groups * nu, P, rng);
    const MatrixXd G = L * L.transpose();
    MatrixXd partial = full;
    partial.bottomRows(Kd / 2).setZero();
    L1BallSolver grown;
    grown.setDictionary(partial, groups).computeWindow(G);
    auto qOf = [&](const MatrixXd& D, const VectorXd& y) {
      VectorXd q(groups * Kd);
      for (int c = 0; c < groups; ++c) q.segment(c * Kd, Kd) = D * (L.middleRows(c * nu, nu) * y);
      return q;
    };
    VectorXd y(P);
    for (int j = 0; j < P; ++j) y[j] = u01(rng);
    VectorXd a = VectorXd::Zero(groups * Kd);
    ASSERT_EQ(grown.solve(qOf(partial, y), caps(groups, 2.0), a), SolverInfo::Success);  // fills the cache
    for (int k = Kd / 2; k < Kd; ++k) {
      const VectorXd atom = full.row(k).transpose();
      grown.replaceAtom(k, atom.data());
    }
    EXPECT_THROW(grown.replaceAtom(Kd, full.row(0).data()), InvalidArgument);
    L1BallSolver fresh;
    fresh.setDictionary(full, groups).computeWindow(G);
    const MatrixXd Q = L1BallSolver::factoredGram(full, G, groups);
    for (int t = 0; t < 6; ++t) {
      for (int j = 0; j < P; ++j) y[j] = u01(rng);
      const VectorXd q = qOf(full, y), m = caps(groups, 0.5 + t);
      VectorXd b = VectorXd::Zero(groups * Kd), c = VectorXd::Zero(groups * Kd);
      ASSERT_EQ(grown.solve(q, m, b, t > 0), SolverInfo::Success) << "groups " << groups << " trial " << t;
      ASSERT_EQ(fresh.solve(q, m, c), SolverInfo::Success);
      const double fb = objective(Q, q, b), fc = objective(Q, q, c);
      EXPECT_NEAR(fb, fc, 1e-9 * std::max(1.0, std::abs(fc))) << "groups " << groups << " trial " << t;
      EXPECT_LE(grown.kktViolation(), 1e-10);
      a = b;
    }
  }
}

TEST(L1BallFactored, SmallCacheStillExact) {
  // A cache barely above the support forces evictions between solves: still the same bits.
  std::mt19937 rng(23);
  std::uniform_real_distribution<double> u01;
  const int Kd = 200, nu = 25, P = 40;
  MatrixXd D(Kd, nu), L(nu, P);
  for (int i = 0; i < Kd; ++i)
    for (int j = 0; j < nu; ++j) D(i, j) = u01(rng) * (u01(rng) < 0.3);
  for (int i = 0; i < nu; ++i)
    for (int j = 0; j < P; ++j) L(i, j) = u01(rng);
  const MatrixXd G = L * L.transpose();
  const MatrixXd Q = L1BallSolver::factoredGram(D, G);
  L1BallSolver full(Q), lazy;
  lazy.setMaxSupport(30).setCacheColumns(1).setDictionary(D).computeWindow(G);
  const MatrixXd A = D * L;
  for (int t = 0; t < 20; ++t) {
    VectorXd y(P);
    for (int j = 0; j < P; ++j) y[j] = u01(rng);
    const VectorXd q = A * y;
    VectorXd a(Kd), b(Kd);
    ASSERT_EQ(full.solve(q, 1.0 + t, a), SolverInfo::Success);
    ASSERT_EQ(lazy.solve(q, 1.0 + t, b), SolverInfo::Success);
    EXPECT_EQ(a, b) << "trial " << t;
  }
}

TEST(L1Ball, SolveDoesNotAllocate) {
  if (!vitrail::test::mallocCounterActive()) GTEST_SKIP() << "allocation counting needs glibc without sanitizers";
  std::mt19937 rng(24);
  std::uniform_real_distribution<double> u01;
  const Problem p = randomProblem(90, 12, rng, 1);
  L1BallSolver s(p.Q, 3);
  VectorXd a = VectorXd::Zero(90), m = caps(3, 0.4);
  const int Kd = 80, nu = 16, P = 10;
  MatrixXd D(Kd, nu), L(nu, P);
  for (int i = 0; i < Kd; ++i)
    for (int j = 0; j < nu; ++j) D(i, j) = u01(rng);
  for (int i = 0; i < nu; ++i)
    for (int j = 0; j < P; ++j) L(i, j) = u01(rng);
  const MatrixXd G = L * L.transpose();
  const VectorXd q2 = D * (L * VectorXd::Ones(P));
  L1BallSolver f;
  f.setDictionary(D);
  VectorXd b = VectorXd::Zero(Kd);
  // A failing problem exercises the fallback too: support limit 1 on a problem that needs more.
  L1BallSolver tiny(p.Q);
  tiny.setMaxSupport(1).setFallbackIterations(50);
  VectorXd c = VectorXd::Zero(90);
  long calls;
  {
    AllocationCounter counter;
    s.solve(p.q, m, a);
    s.solve(p.q, 0.5, a, true);
    s.solvePenalized(p.q, 0.1, a);
    f.computeWindow(G);
    f.solve(q2, 1.0, b);
    f.solve(q2, kInf, b, true);
    tiny.solve(p.q, 5.0, c);
    calls = counter.count();
  }
  EXPECT_EQ(calls, 0);
  EXPECT_TRUE(tiny.usedFallback());
  // The counter works: an Eigen temporary is seen.
  {
    AllocationCounter counter;
    VectorXd tmp = p.Q * a;
    EXPECT_GT(counter.count(), 0);
    (void)tmp;
  }
}

TEST(L1Ball, FallbackWhenTheSupportLimitIsHit) {
  std::mt19937 rng(25);
  const Problem p = randomProblem(30, 20, rng, 0);
  L1BallSolver s(p.Q);
  VectorXd a(30);
  ASSERT_EQ(s.solve(p.q, 3.0, a), SolverInfo::Success);
  ASSERT_GT(s.nonZeros(), 3);
  const double fstar = objective(p.Q, p.q, a);
  s.setMaxSupport(2);
  VectorXd b(30);
  const SolverInfo info = s.solve(p.q, 3.0, b);
  EXPECT_TRUE(s.usedFallback());
  expectFeasible(b, caps(1, 3.0), 1);
  EXPECT_NEAR(objective(p.Q, p.q, b), fstar, 1e-4 * std::abs(fstar));
  EXPECT_TRUE(info == SolverInfo::Success || info == SolverInfo::NoConvergence);
  EXPECT_GE(objective(p.Q, p.q, b), fstar - 1e-10 * std::abs(fstar));
}

TEST(L1BallKernels, CappedSimplexProjection) {
  std::mt19937 rng(26);
  std::normal_distribution<double> n01;
  std::vector<double> v(17), x(17), buf(17);
  for (int t = 0; t < 200; ++t) {
    for (double& e : v) e = n01(rng);
    const double mu = t % 5 == 0 ? 0.0 : std::abs(n01(rng)) * 2;
    detail::projectCappedSimplex(v.data(), 17, mu, x.data(), buf.data());
    // Reference: bisection on τ ≥ 0 for Σ max(v − τ, 0) ≤ μ.
    auto mass = [&](double tau) {
      double s = 0;
      for (double e : v) s += std::max(e - tau, 0.0);
      return s;
    };
    double lo = 0, hi = 10;
    if (mass(0) > mu) {
      for (int i = 0; i < 200; ++i) ((mass(0.5 * (lo + hi)) > mu) ? lo : hi) = 0.5 * (lo + hi);
    } else {
      hi = 0;
    }
    for (int i = 0; i < 17; ++i) EXPECT_NEAR(x[i], std::max(v[i] - hi, 0.0), 1e-12);
  }
}

TEST(CholeskyUpdate, SolvesMatchEigen) {
  std::mt19937 rng(28);
  std::normal_distribution<double> n01;
  for (int n : {1, 2, 5, 13}) {
    const int lda = n + 3;
    MatrixXd B(n, n + 2);
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < n + 2; ++j) B(i, j) = n01(rng);
    const MatrixXd H = B * B.transpose();
    std::vector<double> L(lda * n, 0.0);
    for (int j = 0; j < n; ++j)
      for (int i = j; i < n; ++i) L[j * lda + i] = H(i, j);
    ASSERT_TRUE(dense::choleskyInPlace(L.data(), n, lda));
    VectorXd r(n);
    for (int i = 0; i < n; ++i) r[i] = n01(rng);
    VectorXd z = r;
    dense::choleskySolve(L.data(), n, lda, z.data());
    EXPECT_LE((H * z - r).norm(), 1e-10 * r.norm() * H.norm() * z.norm() / std::max(1e-300, r.norm()) + 1e-12);
    // Backward half: Lᵀ z = r.
    MatrixXd Lm = MatrixXd::Zero(n, n);
    for (int j = 0; j < n; ++j)
      for (int i = j; i < n; ++i) Lm(i, j) = L[j * lda + i];
    VectorXd w = r;
    dense::choleskySolveBackward(L.data(), n, lda, w.data());
    EXPECT_LE((Lm.transpose() * w - r).norm(), 1e-12 * (1 + Lm.norm() * w.norm()));
  }
}

TEST(CholeskyUpdate, AppendAndRemoveMatchRefactorisation) {
  std::mt19937 rng(27);
  std::normal_distribution<double> n01;
  const int n = 9, lda = 12;
  MatrixXd B(n, n + 3);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n + 3; ++j) B(i, j) = n01(rng);
  const MatrixXd H = B * B.transpose();
  std::vector<double> L(lda * lda, 0.0), h(n);
  for (int k = 0; k < n; ++k) {
    for (int i = 0; i < k; ++i) h[i] = H(i, k);
    ASSERT_TRUE(dense::choleskyAppend(L.data(), k, lda, h.data(), H(k, k), 1e-13));
  }
  std::vector<int> keep(n);
  for (int i = 0; i < n; ++i) keep[i] = i;
  for (int p : {3, 0, 5}) {
    const int k = int(keep.size());
    dense::choleskyRemove(L.data(), k, lda, p);
    keep.erase(keep.begin() + p);
    MatrixXd Lk = MatrixXd::Zero(k - 1, k - 1);
    for (int j = 0; j < k - 1; ++j)
      for (int i = j; i < k - 1; ++i) Lk(i, j) = L[j * lda + i];
    MatrixXd Hk(k - 1, k - 1);
    for (int i = 0; i < k - 1; ++i)
      for (int j = 0; j < k - 1; ++j) Hk(i, j) = H(keep[i], keep[j]);
    EXPECT_LE((Lk * Lk.transpose() - Hk).norm(), 1e-12 * H.norm());
    for (int i = 0; i < k - 1; ++i) EXPECT_GT(Lk(i, i), 0.0);
  }
  // A duplicated column is refused.
  for (int i = 0; i < int(keep.size()); ++i) h[i] = H(keep[i], keep[1]);
  EXPECT_FALSE(dense::choleskyAppend(L.data(), int(keep.size()), lda, h.data(), H(keep[1], keep[1]), 1e-13));
}
