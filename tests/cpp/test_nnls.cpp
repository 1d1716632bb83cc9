// NnlsSolver (eq. 7's per-pixel solver): KKT conditions on random problems, a brute-force
// oracle on small ones, warm starts, repeated use of one object, degenerate sizes and inputs.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <numeric>
#include <cmath>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "vitrail/model/error.h"
#include "vitrail/solvers/nnls.h"
#include "alloc_counter.h"

using namespace vitrail;
using Eigen::MatrixXd;
using Eigen::VectorXd;

namespace {

// Stated tolerance of the KKT checks, relative to s = max(|b|_inf, max_i G_ii |x|_inf): the
// solver's default, which Success promises (nnls.h).
constexpr double kKktTol = 1e-10;

MatrixXd gaussian(int rows, int cols, std::mt19937_64& rng) {
  std::normal_distribution<double> n(0.0, 1.0);
  MatrixXd A(rows, cols);
  for (int j = 0; j < cols; ++j)
    for (int i = 0; i < rows; ++i) A(i, j) = n(rng);
  return A;
}

VectorXd gaussianVec(int n, std::mt19937_64& rng) { return gaussian(n, 1, rng).col(0); }

VectorXd uniformVec(int n, double lo, double hi, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(lo, hi);
  VectorXd v(n);
  for (int i = 0; i < n; ++i) v[i] = u(rng);
  return v;
}

double objective(const MatrixXd& A, const VectorXd& y, const VectorXd& x) {
  return 0.5 * (A * x - y).squaredNorm();
}

// Largest relative KKT violation of x for min 1/2 x'Gx - b'x s.t. x >= 0, or +inf if infeasible.
double kktViolation(const MatrixXd& G, const VectorXd& b, const VectorXd& x) {
  if (!x.allFinite() || (x.array() < 0).any()) return std::numeric_limits<double>::infinity();
  const VectorXd g = G * x - b;
  const double scale = std::max({b.size() ? b.lpNorm<Eigen::Infinity>() : 0.0,
                                 G.size() ? G.diagonal().cwiseAbs().maxCoeff() * x.lpNorm<Eigen::Infinity>() : 0.0,
                                 1e-300});
  double worst = 0;
  for (int i = 0; i < x.size(); ++i) worst = std::max(worst, x[i] > 0 ? std::abs(g[i]) : std::max(0.0, -g[i]));
  return worst / scale;
}

// The exact NNLS minimum by enumeration: the optimum is the least-squares solution on its
// support, so min over supports F whose LS solution is non-negative of the objective is exact.
double bruteForceMinimum(const MatrixXd& A, const VectorXd& y) {
  const int n = int(A.cols());
  double best = 0.5 * y.squaredNorm();  // F = {} (x = 0)
  for (unsigned mask = 1; mask < (1u << n); ++mask) {
    std::vector<int> F;
    for (int i = 0; i < n; ++i)
      if (mask & (1u << i)) F.push_back(i);
    MatrixXd AF(A.rows(), F.size());
    for (std::size_t k = 0; k < F.size(); ++k) AF.col(k) = A.col(F[k]);
    const VectorXd z = AF.completeOrthogonalDecomposition().solve(y);
    if ((z.array() < 0).any()) continue;
    best = std::min(best, 0.5 * (AF * z - y).squaredNorm());
  }
  return best;
}

struct Problem {
  MatrixXd A;
  VectorXd y;
  MatrixXd G() const { return A.transpose() * A; }
  VectorXd b() const { return A.transpose() * y; }
};

Problem makeProblem(const std::string& kind, std::mt19937_64& rng, int m, int n) {
  Problem p;
  if (kind == "gaussian") {
    p.A = gaussian(m, n, rng);
    p.y = gaussianVec(m, rng);
  } else if (kind == "duplicated") {
    const int k = std::max(1, n / 2);
    MatrixXd B = gaussian(m, k, rng);
    p.A.resize(m, n);
    for (int j = 0; j < n; ++j) p.A.col(j) = (1.0 + (j / k)) * B.col(j % k);
    p.y = gaussianVec(m, rng);
  } else if (kind == "nonnegative") {
    std::uniform_real_distribution<double> u(0, 1);
    p.A = gaussian(m, n, rng).cwiseAbs();
    VectorXd x0 = uniformVec(n, 0, 1, rng);
    for (int i = 0; i < n; ++i)
      if (u(rng) < 0.5) x0[i] = 0;
    p.y = p.A * x0 + 0.01 * gaussianVec(m, rng);
  } else if (kind == "negative") {
    p.A = gaussian(m, n, rng);
    p.y = -p.A * uniformVec(n, 0.5, 1.0, rng);
  } else if (kind == "ill") {
    const MatrixXd U = gaussian(m, n, rng).householderQr().householderQ() * MatrixXd::Identity(m, n);
    const MatrixXd V = gaussian(n, n, rng).householderQr().householderQ();
    VectorXd s(n);
    for (int i = 0; i < n; ++i) s[i] = std::pow(10.0, -6.0 * i / std::max(1, n - 1));
    p.A = U * s.asDiagonal() * V.transpose();
    p.y = gaussianVec(m, rng);
  } else {
    ADD_FAILURE() << "unknown kind " << kind;
  }
  return p;
}

}  // namespace

class NnlsRandom : public ::testing::TestWithParam<std::tuple<std::string, int, int>> {};

TEST_P(NnlsRandom, KktHoldsAndStatusIsSuccess) {
  const auto& [kind, m, n] = GetParam();
  for (int seed = 0; seed < 8; ++seed) {
    std::mt19937_64 rng(1000 * seed + m + 7 * n);
    const Problem p = makeProblem(kind, rng, m, n);
    NnlsSolver s(p.G());
    VectorXd x(n);
    const SolverInfo info = s.solve(p.b(), x);
    EXPECT_EQ(info, SolverInfo::Success) << kind << " seed " << seed;
    EXPECT_LE(kktViolation(p.G(), p.b(), x), kKktTol) << kind << " seed " << seed;
    EXPECT_LE(s.kktViolation(), 1e-7);
    // The solver's own objective is 1/2 x'Gx - b'x.
    EXPECT_NEAR(s.objective(p.b(), x), objective(p.A, p.y, x) - 0.5 * p.y.squaredNorm(),
                1e-9 * (1 + p.y.squaredNorm()));
  }
}

INSTANTIATE_TEST_SUITE_P(Shapes, NnlsRandom,
                         ::testing::Values(std::make_tuple("gaussian", 105, 81), std::make_tuple("gaussian", 81, 81),
                                           std::make_tuple("gaussian", 40, 81), std::make_tuple("duplicated", 60, 30),
                                           std::make_tuple("nonnegative", 105, 81),
                                           std::make_tuple("negative", 50, 30), std::make_tuple("ill", 105, 81)));

class NnlsBruteForce : public ::testing::TestWithParam<std::tuple<std::string, int, int>> {};

TEST_P(NnlsBruteForce, ObjectiveEqualsEnumeratedOptimum) {
  const auto& [kind, m, n] = GetParam();
  for (int seed = 0; seed < 12; ++seed) {
    std::mt19937_64 rng(77 + 31 * seed + m * n);
    const Problem p = makeProblem(kind, rng, m, n);
    const double fStar = bruteForceMinimum(p.A, p.y);
    for (bool pd : {true, false}) {
      NnlsSolver s(p.G());
      s.setPrimalDual(pd);
      VectorXd x(n);
      s.solve(p.b(), x);
      ASSERT_TRUE((x.array() >= 0).all());
      const double f = objective(p.A, p.y, x);
      EXPECT_NEAR(f, fStar, 1e-9 * (1 + fStar)) << kind << " seed " << seed << " primalDual " << pd;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Small, NnlsBruteForce,
                         ::testing::Values(std::make_tuple("gaussian", 20, 8), std::make_tuple("gaussian", 8, 8),
                                           std::make_tuple("gaussian", 4, 8), std::make_tuple("duplicated", 12, 8),
                                           std::make_tuple("nonnegative", 15, 9), std::make_tuple("negative", 12, 7)));

TEST(NnlsSolver, WarmStartsAndPrimalDualOffReachTheSameObjective) {
  std::mt19937_64 rng(5);
  for (const char* kind : {"gaussian", "duplicated", "nonnegative", "ill"}) {
    const Problem p = makeProblem(kind, rng, 105, 81);
    const MatrixXd G = p.G();
    const VectorXd b = p.b();
    NnlsSolver s(G);
    VectorXd x0(81);
    ASSERT_EQ(s.solve(b, x0), SolverInfo::Success);
    const double f0 = s.objective(b, x0);
    const double tol = 1e-9 * (std::abs(f0) + 1);
    const VectorXd starts[] = {x0, uniformVec(81, 0, 2, rng), gaussianVec(81, rng), VectorXd::Zero(81)};
    for (const VectorXd& start : starts)
      for (bool pd : {true, false}) {
        s.setPrimalDual(pd);
        VectorXd x = start;
        EXPECT_EQ(s.solve(b, x, /*warmStart=*/true), SolverInfo::Success) << kind;
        EXPECT_NEAR(s.objective(b, x), f0, tol) << kind << " primalDual " << pd;
        EXPECT_LE(kktViolation(G, b, x), kKktTol) << kind;
      }
    s.setPrimalDual(true);
    // From the optimum, one factorisation confirms it.
    VectorXd x = x0;
    s.solve(b, x, true);
    EXPECT_EQ(s.iterations(), 1) << kind;
    EXPECT_FALSE(s.usedFallback()) << kind;
  }
}

// A window under sky-like light: frames that are smooth mixtures of a few fields (singular
// values falling over three decades, all positive), and a row of pixels whose sparse
// non-negative rows move between neighbours, each solved warm from the one before.
struct SkyWindow {
  MatrixXd G;
  std::vector<VectorXd> b;
};
SkyWindow skyWindow(std::mt19937_64& rng, int nu, int P, int pixels) {
  const MatrixXd U = gaussian(nu, 12, rng).householderQr().householderQ() * MatrixXd::Identity(nu, 12);
  MatrixXd mix = gaussian(12, P, rng);
  for (int i = 0; i < 12; ++i) mix.row(i) *= std::pow(10.0, -3.0 * i / 11);
  MatrixXd A = U * mix;
  A.array() += 1.5 * A.cwiseAbs().maxCoeff();  // positive light with a bright mean
  A += 1e-3 * gaussian(nu, P, rng);
  SkyWindow w;
  w.G = A * A.transpose();
  std::uniform_int_distribution<int> cell(0, nu - 1);
  for (int k = 0; k < pixels; ++k) {
    VectorXd x = VectorXd::Zero(nu);
    for (int j = 0; j < 16; ++j) x[cell(rng)] = uniformVec(1, 0.01, 0.1, rng)[0];
    const VectorXd y = A.transpose() * x + 0.01 * x.sum() * gaussianVec(P, rng);
    w.b.push_back(A * y);
  }
  return w;
}

TEST(NnlsSolver, WarmPathIsChosenPerGramAndEveryAnswerIsTheMinimiser) {
  std::mt19937_64 rng(17);
  for (const char* kind : {"sky", "gaussian"}) {
    SkyWindow w;
    if (std::string(kind) == "sky") {
      w = skyWindow(rng, 81, 138, 24);
    } else {
      const Problem p = makeProblem("gaussian", rng, 138, 81);
      w.G = p.G();
      for (int k = 0; k < 24; ++k)
        w.b.push_back(p.A.transpose() * (p.A * uniformVec(81, -0.2, 1, rng).cwiseMax(0) + 0.05 * gaussianVec(138, rng)));
    }
    NnlsSolver s(w.G), twin(w.G), cold(w.G);
    VectorXd x = VectorXd::Zero(81), xt = x;
    int warmLh = 0;
    for (std::size_t k = 0; k < w.b.size(); ++k) {
      ASSERT_EQ(s.solve(w.b[k], x, true), SolverInfo::Success) << kind << " pixel " << k;
      EXPECT_LE(kktViolation(w.G, w.b[k], x), kKktTol) << kind;
      // The Gram's first warm solve always sweeps (then a cycling sweep, or most of three slow
      // ones, hand over).
      if (k == 0) {
        EXPECT_FALSE(s.usedWarmLawsonHanson()) << kind;
      }
      warmLh += s.usedWarmLawsonHanson();
      VectorXd xc(81);
      ASSERT_EQ(cold.solve(w.b[k], xc), SolverInfo::Success);
      EXPECT_NEAR(s.objective(w.b[k], x), cold.objective(w.b[k], xc), 1e-9 * (std::abs(cold.objective(w.b[k], xc)) + 1));
      // The path depends on the Gram's own solves only: the same sequence, the same bits.
      twin.solve(w.b[k], xt, true);
      ASSERT_EQ(x, xt) << kind << " pixel " << k;
    }
    if (std::string(kind) == "sky")
      EXPECT_GE(warmLh, int(w.b.size()) - 3) << "slow sweeps under sky-like light hand over to Lawson-Hanson";
    else
      EXPECT_EQ(warmLh, 0) << "well-conditioned Gaussian patterns keep the sweep";
    // A new Gram probes again.
    s.compute(w.G);
    x.setZero();
    s.solve(w.b[0], x, true);
    EXPECT_FALSE(s.usedWarmLawsonHanson());
    // Shared across Grams (a row of alike windows): the next Gram starts on the path chosen,
    // until resetWarmPath().
    NnlsSolver shared;
    shared.setShareWarmPath(true).compute(w.G);
    VectorXd xs = VectorXd::Zero(81);
    for (std::size_t k = 0; k < w.b.size(); ++k) shared.solve(w.b[k], xs, true);
    shared.compute(w.G);
    shared.solve(w.b[0], xs, true);
    EXPECT_EQ(shared.usedWarmLawsonHanson(), std::string(kind) == "sky") << kind;
    EXPECT_LE(kktViolation(w.G, w.b[0], xs), kKktTol) << kind;
    shared.resetWarmPath();
    shared.solve(w.b[1], xs, true);
    EXPECT_FALSE(shared.usedWarmLawsonHanson()) << kind;
  }
}

TEST(NnlsSolver, NonFiniteWarmStartIsIgnored) {
  std::mt19937_64 rng(6);
  const Problem p = makeProblem("gaussian", rng, 30, 10);
  NnlsSolver s(p.G());
  VectorXd ref(10);
  s.solve(p.b(), ref);
  VectorXd x = VectorXd::Constant(10, std::numeric_limits<double>::quiet_NaN());
  EXPECT_EQ(s.solve(p.b(), x, true), SolverInfo::Success);
  EXPECT_NEAR(s.objective(p.b(), x), s.objective(p.b(), ref), 1e-12 * (1 + std::abs(s.objective(p.b(), ref))));
}

TEST(NnlsSolver, RepeatedComputeAndSolveOnOneObject) {
  std::mt19937_64 rng(7);
  const Problem p1 = makeProblem("gaussian", rng, 40, 25);
  const Problem p2 = makeProblem("nonnegative", rng, 30, 12);
  const Problem p3 = makeProblem("gaussian", rng, 5, 9);  // rank-deficient G
  auto fresh = [](const Problem& p) {
    NnlsSolver s(p.G());
    VectorXd x(p.A.cols());
    s.solve(p.b(), x);
    return x;
  };
  const VectorXd r1 = fresh(p1), r2 = fresh(p2), r3 = fresh(p3);
  NnlsSolver s;
  for (int round = 0; round < 3; ++round) {
    for (const auto* pr : {&p1, &p3, &p2, &p1}) {
      s.compute(pr->G());
      EXPECT_EQ(s.size(), pr->A.cols());
      VectorXd x(pr->A.cols());
      s.solve(pr->b(), x);
      const VectorXd& ref = pr == &p1 ? r1 : pr == &p2 ? r2 : r3;
      EXPECT_EQ(x, ref) << "round " << round;  // bit-identical to a fresh solver
      // Solving twice in a row gives the same answer as well.
      VectorXd x2(pr->A.cols());
      s.solve(pr->b(), x2);
      EXPECT_EQ(x2, ref);
    }
  }
  // Many right-hand sides on one factorised Gram (the per-window use in recovery).
  s.compute(p1.G());
  for (int k = 0; k < 20; ++k) {
    const VectorXd y = gaussianVec(40, rng);
    const VectorXd b = p1.A.transpose() * y;
    VectorXd x(25);
    EXPECT_EQ(s.solve(b, x), SolverInfo::Success);
    EXPECT_LE(kktViolation(p1.G(), b, x), kKktTol);
  }
}

TEST(NnlsSolver, EmptyProblem) {
  NnlsSolver s(MatrixXd(0, 0));
  VectorXd x(0);
  EXPECT_EQ(s.solve(VectorXd(0), x), SolverInfo::Success);
  EXPECT_EQ(s.size(), 0);
  EXPECT_EQ(s.iterations(), 0);
}

TEST(NnlsSolver, OneVariableClosedForm) {
  NnlsSolver s;
  for (double g : {0.25, 1.0, 9.0})
    for (double b : {-3.0, 0.0, 2.0, 1e-8}) {
      s.compute(MatrixXd::Constant(1, 1, g));
      VectorXd x = VectorXd::Constant(1, 5.0);
      EXPECT_EQ(s.solve(VectorXd::Constant(1, b), x), SolverInfo::Success);
      EXPECT_NEAR(x[0], std::max(0.0, b / g), 1e-10 * std::abs(b / g)) << "g " << g << " b " << b;
      VectorXd w = VectorXd::Constant(1, 5.0);
      EXPECT_EQ(s.solve(VectorXd::Constant(1, b), w, true), SolverInfo::Success);
      EXPECT_NEAR(w[0], std::max(0.0, b / g), 1e-10 * std::abs(b / g));
    }
}

TEST(NnlsSolver, ZeroGramAndZeroRhs) {
  NnlsSolver s(MatrixXd::Zero(4, 4));
  VectorXd x = VectorXd::Ones(4);
  EXPECT_EQ(s.solve(VectorXd::Zero(4), x), SolverInfo::Success);
  EXPECT_EQ(x, VectorXd::Zero(4));
  std::mt19937_64 rng(8);
  const Problem p = makeProblem("gaussian", rng, 20, 6);
  s.compute(p.G());
  x.setOnes(6);
  EXPECT_EQ(s.solve(VectorXd::Zero(6), x, true), SolverInfo::Success);
  EXPECT_EQ(x, VectorXd::Zero(6));
}

TEST(NnlsSolver, OrthogonalColumnsGiveClippedProjection) {
  std::mt19937_64 rng(9);
  const MatrixXd Q = gaussian(30, 12, rng).householderQr().householderQ() * MatrixXd::Identity(30, 12);
  const VectorXd y = gaussianVec(30, rng);
  NnlsSolver s(Q.transpose() * Q);
  VectorXd x(12);
  EXPECT_EQ(s.solve(Q.transpose() * y, x), SolverInfo::Success);
  EXPECT_LE((x - (Q.transpose() * y).cwiseMax(0.0)).lpNorm<Eigen::Infinity>(), 1e-10);
}

TEST(NnlsSolver, NonFiniteInputIsInvalidAndZeroed) {
  std::mt19937_64 rng(10);
  const Problem p = makeProblem("gaussian", rng, 20, 6);
  NnlsSolver s(p.G());
  for (double bad : {std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity(),
                     -std::numeric_limits<double>::infinity()}) {
    VectorXd b = p.b();
    b[3] = bad;
    VectorXd x = VectorXd::Ones(6);
    EXPECT_EQ(s.solve(b, x, true), SolverInfo::InvalidInput);
    EXPECT_EQ(x, VectorXd::Zero(6));
    EXPECT_EQ(s.info(), SolverInfo::InvalidInput);
  }
  MatrixXd G = p.G();
  G(1, 2) = G(2, 1) = std::numeric_limits<double>::quiet_NaN();
  s.compute(G);
  VectorXd x = VectorXd::Ones(6);
  EXPECT_EQ(s.solve(p.b(), x), SolverInfo::InvalidInput);
  EXPECT_EQ(x, VectorXd::Zero(6));
  // The object recovers after a bad input.
  s.compute(p.G());
  EXPECT_EQ(s.solve(p.b(), x), SolverInfo::Success);
  EXPECT_EQ(s.info(), SolverInfo::Success);
}

TEST(NnlsSolver, SizeErrorsThrowInvalidArgument) {
  NnlsSolver s;
  EXPECT_THROW(s.compute(MatrixXd::Zero(3, 4)), InvalidArgument);
  s.compute(MatrixXd::Identity(3, 3));
  VectorXd x(3), bad(2);
  EXPECT_THROW(s.solve(bad, x), InvalidArgument);
  EXPECT_THROW(s.solve(VectorXd::Ones(3), bad), InvalidArgument);
  try {
    s.solve(VectorXd::Ones(4), x);
    FAIL() << "no throw";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("n=3"), std::string::npos) << e.what();
  }
}

TEST(NnlsSolver, IterationLimitGivesNoConvergenceButFeasiblePoint) {
  std::mt19937_64 rng(11);
  const MatrixXd A = gaussian(60, 30, rng).cwiseAbs();
  const VectorXd y = A * uniformVec(30, 0.5, 1.0, rng);  // dense positive solution: ~30 LH steps
  NnlsSolver s(A.transpose() * A);
  s.setPrimalDual(false).setMaxIterations(3);
  VectorXd x(30);
  EXPECT_EQ(s.solve(A.transpose() * y, x), SolverInfo::NoConvergence);
  EXPECT_TRUE(x.allFinite());
  EXPECT_TRUE((x.array() >= 0).all());
  EXPECT_LE((x.array() > 0).count(), 3);
  EXPECT_GT(s.kktViolation(), 1e-6);
  s.setMaxIterations(0);
  EXPECT_EQ(s.solve(A.transpose() * y, x), SolverInfo::Success);
}

TEST(NnlsSolver, UnderdeterminedColdLawsonHansonIsBasic) {
  // P < n: Lawson-Hanson from zero returns a basic solution (at most P non-zeros, nnls.h).
  std::mt19937_64 rng(12);
  for (int trial = 0; trial < 200; ++trial) {
    const int P = 1 + trial % 4, n = 9;
    const MatrixXd Ln = gaussian(n, P, rng);  // variables x frames, as L_n in eq. (7)
    const VectorXd y = gaussianVec(P, rng);
    NnlsSolver s(Ln * Ln.transpose());
    s.setPrimalDual(false);
    VectorXd x(n);
    s.solve(Ln * y, x);
    EXPECT_LE((x.array() > 0).count(), P) << "trial " << trial;
    EXPECT_LE(kktViolation(Ln * Ln.transpose(), Ln * y, x), kKktTol);
  }
}

TEST(NnlsSolver, UnderdeterminedWarmLawsonHansonIsBasic) {
  // nnls.h: with the primal-dual sweep off, "Lawson-Hanson from the start point then gives the
  // sparse minimiser (at most P non-zeros)". Warm starts with at most P non-zeros, as the
  // recovery passes from a neighbouring pixel, must keep that.
  std::mt19937_64 rng(13);
  int violations = 0, trials = 0;
  for (int trial = 0; trial < 300; ++trial) {
    const int P = 1 + trial % 4, n = 9;
    const MatrixXd Ln = gaussian(n, P, rng);
    const VectorXd y = gaussianVec(P, rng);
    NnlsSolver s(Ln * Ln.transpose());
    s.setPrimalDual(false);
    for (int k = 0; k < 5; ++k) {
      VectorXd x = VectorXd::Zero(n);
      std::vector<int> idx(n);
      std::iota(idx.begin(), idx.end(), 0);
      std::shuffle(idx.begin(), idx.end(), rng);
      for (int i = 0; i < P; ++i) x[idx[i]] = uniformVec(1, 0.1, 1.0, rng)[0];
      s.solve(Ln * y, x, /*warmStart=*/true);
      ++trials;
      if ((x.array() > 0).count() > P) ++violations;
      EXPECT_LE(kktViolation(Ln * Ln.transpose(), Ln * y, x), kKktTol);
    }
  }
  EXPECT_EQ(violations, 0) << violations << " of " << trials
                           << " warm-started under-determined solves returned more than P non-zeros";
}

TEST(NnlsSolver, CopiesAreIndependent) {
  std::mt19937_64 rng(14);
  const Problem p = makeProblem("gaussian", rng, 40, 20);
  VectorXd ref(20);
  NnlsSolver(p.G()).solve(p.b(), ref);
  NnlsSolver copy;
  {
    NnlsSolver original(p.G());
    VectorXd x(20);
    original.solve(p.b(), x);  // leaves internal state pointing at its own Gram
    copy = original;
  }  // original destroyed
  VectorXd x(20);
  EXPECT_EQ(copy.solve(p.b(), x), SolverInfo::Success);
  EXPECT_EQ(x, ref);
}

namespace {
// Non-negative A (P x n) = rank-r non-negative product + eps * uniform: nearly parallel columns,
// cond(A) ~ 1/eps, as L_n under smooth natural light.
Problem nearRankDeficient(std::mt19937_64& rng, int P, int n, int rank, double eps, double noise) {
  std::uniform_real_distribution<double> u(0, 1);
  MatrixXd B(P, rank), C(rank, n), E(P, n);
  for (int i = 0; i < B.size(); ++i) B.data()[i] = u(rng);
  for (int i = 0; i < C.size(); ++i) C.data()[i] = u(rng);
  for (int i = 0; i < E.size(); ++i) E.data()[i] = u(rng);
  Problem p;
  p.A = B * C + eps * E;
  VectorXd x0 = gaussianVec(n, rng).cwiseMax(0.0);
  p.y = p.A * x0 + noise * gaussianVec(P, rng);
  return p;
}
}  // namespace

TEST(NnlsSolver, IllConditionedStatusIsHonestAndReachesTolerance) {
  // cond(A) 1e5..1e8 (cond(G) up to 1e16). The old solver reported Success from Lawson-Hanson
  // with KKT errors up to ~1e-6 on such problems (excluded "dependent" columns were never
  // checked) and accepted sweeps 1000x above tolerance; it also gave up on many of them.
  std::mt19937_64 rng(21);
  int trials = 0, successes = 0, polished = 0;
  for (int rank : {1, 2, 3})
    for (double eps : {1e-5, 1e-6, 1e-7})
      for (int rep = 0; rep < 8; ++rep) {
        const Problem p = nearRankDeficient(rng, 60, 20, rank, eps, rep % 2 ? 1.0 : 0.01);
        NnlsSolver s(p.G());
        VectorXd x(20);
        const SolverInfo info = s.solve(p.b(), x);
        const double kkt = kktViolation(p.G(), p.b(), x);
        ++trials;
        successes += info == SolverInfo::Success;
        polished += s.polished();
        ASSERT_TRUE(x.allFinite());
        ASSERT_TRUE((x.array() >= 0).all());
        EXPECT_NEAR(s.kktViolation(), kkt, 1e-3 * kkt + 1e-15);
        EXPECT_EQ(info == SolverInfo::Success, kkt <= kKktTol * (1 + 1e-3))
            << "rank " << rank << " eps " << eps << " status " << toString(info) << " kkt " << kkt;
      }
  EXPECT_EQ(successes, trials) << "double precision reaches the tolerance on all of these";
  EXPECT_GT(polished, 0) << "the family should exercise the polishing stage";
}

TEST(NnlsSolver, UnreachableToleranceIsReportedWithTheAchievedValue) {
  // 1e-20 is below the gradient's own rounding (~n eps): no double-precision point meets it.
  // The old solver called ~1e-15 a Success (it accepted 1e3 x tol + 1e-12).
  std::mt19937_64 rng(22);
  const Problem p = makeProblem("nonnegative", rng, 105, 81);
  for (bool pd : {true, false}) {
    NnlsSolver ref(p.G());
    VectorXd xr(81);
    ASSERT_EQ(ref.solve(p.b(), xr), SolverInfo::Success);
    NnlsSolver s(p.G());
    s.setTolerance(1e-20).setPrimalDual(pd);
    VectorXd x(81);
    const SolverInfo info = s.solve(p.b(), x);
    EXPECT_TRUE(info == SolverInfo::NoConvergence || info == SolverInfo::NumericalIssue) << toString(info);
    const double kkt = kktViolation(p.G(), p.b(), x);
    EXPECT_GT(kkt, 1e-20);
    EXPECT_LE(kkt, kKktTol);  // still the best point found, optimal for any practical purpose
    EXPECT_NEAR(s.kktViolation(), kkt, 1e-3 * kkt + 81 * 1e-16);  // both are rounded gradients
    EXPECT_TRUE((x.array() >= 0).all());
    EXPECT_LE(objective(p.A, p.y, x), objective(p.A, p.y, xr) * (1 + 1e-12) + 1e-14 * p.y.squaredNorm());
  }
}

TEST(NnlsSolver, SolveAllocatesNothingIncludingThePolish) {
  if (!vitrail::test::mallocCounterActive()) GTEST_SKIP() << "allocation counting needs glibc without sanitizers";
  std::mt19937_64 rng(23);
  const Problem easy = makeProblem("nonnegative", rng, 105, 81);
  Problem hard;
  NnlsSolver probe;
  for (int tries = 0; tries < 200; ++tries) {  // an ill-conditioned problem that needs the polish
    hard = nearRankDeficient(rng, 60, 20, 1 + tries % 3, tries % 2 ? 1e-5 : 1e-6, tries % 4 < 2 ? 1.0 : 0.01);
    VectorXd x(20);
    probe.compute(hard.G()).solve(hard.b(), x);
    if (probe.polished()) break;
  }
  ASSERT_TRUE(probe.polished());
  NnlsSolver e(easy.G()), h(hard.G()), limited(easy.G());
  limited.setPrimalDual(false).setMaxIterations(3);
  const VectorXd be = easy.b(), bh = hard.b();
  VectorXd xe = VectorXd::Zero(81), xh = VectorXd::Zero(20), xl = VectorXd::Zero(81);
  long calls;
  bool hardPolished;
  {
    vitrail::test::AllocationCounter counter;
    e.solve(be, xe);
    e.solve(be, xe, /*warmStart=*/true);
    h.solve(bh, xh);
    hardPolished = h.polished();
    h.solve(bh, xh, /*warmStart=*/true);
    limited.solve(be, xl);
    calls = counter.count();
  }
  EXPECT_EQ(calls, 0);
  EXPECT_TRUE(hardPolished);
  EXPECT_EQ(limited.info(), SolverInfo::NoConvergence);
}

TEST(DenseCholesky, InPlaceFactorAndSolveMatchEigen) {
  std::mt19937_64 rng(15);
  for (int k : {1, 2, 5, 17}) {
    const MatrixXd B = gaussian(k + 3, k, rng);
    const MatrixXd A = B.transpose() * B;
    MatrixXd L = A;
    ASSERT_TRUE(dense::choleskyInPlace(L.data(), k, k));
    const VectorXd r = gaussianVec(k, rng);
    VectorXd z = r;
    dense::choleskySolveInPlace(L.data(), k, k, z.data());
    EXPECT_LE((A * z - r).norm(), 1e-10 * (1 + r.norm()) * A.norm() / A.ldlt().rcond()) << k;
    EXPECT_LE((z - A.ldlt().solve(r)).norm(), 1e-8 * (1 + z.norm())) << k;
  }
  MatrixXd notPd = MatrixXd::Identity(3, 3);
  notPd(2, 2) = -1;
  EXPECT_FALSE(dense::choleskyInPlace(notPd.data(), 3, 3));
}

TEST(DenseCholesky, ActiveSetAddRemoveMatchesRefactorisation) {
  // Random add/remove sequences: the updated factor solves (G_FF + rho I) z = r like a fresh one.
  std::mt19937_64 rng(16);
  const int n = 24;
  const MatrixXd B = gaussian(40, n, rng);
  const MatrixXd G = B.transpose() * B;
  const double rho = 1e-13 * G.diagonal().maxCoeff();
  dense::ActiveCholesky chol;
  chol.reset(G.data(), n, n, rho);
  std::vector<int> set;
  std::uniform_int_distribution<int> pick(0, n - 1);
  for (int step = 0; step < 400; ++step) {
    const int t = pick(rng);
    const int pos = chol.find(t);
    if (pos < 0) {
      ASSERT_TRUE(chol.add(t)) << "step " << step;
      set.push_back(t);
    } else {
      chol.remove(pos);
      set.erase(set.begin() + pos);
    }
    ASSERT_EQ(chol.size(), int(set.size()));
    for (int p = 0; p < chol.size(); ++p) ASSERT_EQ(chol.index(p), set[p]);
    const int k = int(set.size());
    if (k == 0) continue;
    MatrixXd GF(k, k);
    for (int a = 0; a < k; ++a)
      for (int b = 0; b < k; ++b) GF(a, b) = G(set[a], set[b]) + (a == b ? rho : 0.0);
    const VectorXd r = gaussianVec(k, rng);
    VectorXd z = r;
    chol.solve(z.data());
    const VectorXd ref = GF.ldlt().solve(r);
    ASSERT_LE((z - ref).norm(), 1e-8 * (1 + ref.norm())) << "step " << step << " k " << k;
  }
  // A column dependent on the set is refused and leaves the set unchanged.
  MatrixXd D = G;
  D.col(3) = D.col(1);
  D.row(3) = D.row(1);
  chol.reset(D.data(), n, n, rho);
  ASSERT_TRUE(chol.add(1));
  EXPECT_FALSE(chol.add(3));
  EXPECT_EQ(chol.size(), 1);
  EXPECT_TRUE(chol.add(2));
  // A nearly dependent column (relative pivot ~1e-12, an ill-conditioned window's) is refused at
  // the default threshold but admitted at a smaller one, and the factor still solves the
  // ridged block accurately.
  MatrixXd B2 = B;
  B2.col(3) = B.col(1) + 1e-6 * B.col(5).norm() / B.col(7).norm() * B.col(7);
  const MatrixXd N = B2.transpose() * B2;
  chol.reset(N.data(), n, n, rho);
  ASSERT_TRUE(chol.add(1));
  EXPECT_FALSE(chol.add(3));
  ASSERT_TRUE(chol.add(3, 1e-14));
  MatrixXd NF(2, 2);
  NF << N(1, 1) + rho, N(1, 3), N(3, 1), N(3, 3) + rho;
  VectorXd r2 = gaussianVec(2, rng), z2 = r2;
  chol.solve(z2.data());
  EXPECT_LE((NF * z2 - r2).norm(), 1e-12 * NF.norm() * z2.norm());
}
