// What a window's light can determine (recovery/windows.h) and the observations a fit may use
// (saturation, missing frames; recovery/banded.h): against closed forms and an SVD.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "vitrail/model/error.h"
#include "vitrail/recovery/banded.h"
#include "vitrail/recovery/windows.h"

using namespace vitrail;
using Eigen::MatrixXd;
using Eigen::VectorXd;

namespace {

std::vector<int> allFrames(int P) {
  std::vector<int> f(P);
  for (int p = 0; p < P; ++p) f[p] = p;
  return f;
}

// Σ s_i²/(s_i² + λ) (u_iᵀ1)² / n over the lit rows, λ = 1e-4 tr(AAᵀ): the definition, by SVD.
double uniformSeenBySvd(const MatrixXd& a) {
  const Eigen::JacobiSVD<MatrixXd> svd(a, Eigen::ComputeThinU);
  const double lambda = 1e-4 * a.squaredNorm();
  const VectorXd proj = svd.matrixU().transpose() * VectorXd::Ones(a.rows());
  double seen = 0;
  for (int i = 0; i < int(svd.singularValues().size()); ++i) {
    const double s2 = svd.singularValues()[i] * svd.singularValues()[i];
    seen += s2 / (s2 + lambda) * proj[i] * proj[i];
  }
  return seen / double(a.rows());
}

}  // namespace

TEST(ConditionLowerBound, NeverAboveTheTrueConditionNumberAndExactOnDiagonals) {
  MatrixXd d = MatrixXd::Zero(3, 3);
  d.diagonal() << 1, 1e2, 1e4;  // A = diag(1, 10, 100)
  EXPECT_NEAR(conditionLowerBound(d), 100, 1e-9);
  std::mt19937_64 rng(3);
  std::normal_distribution<double> n(0, 1);
  for (int trial = 0; trial < 20; ++trial) {
    MatrixXd a(6, 9);
    for (int i = 0; i < a.size(); ++i) a.data()[i] = n(rng) * std::pow(10.0, (i % 6) - 3);
    const Eigen::JacobiSVD<MatrixXd> svd(a);
    const double kappa = svd.singularValues()(0) / svd.singularValues()(5);
    const double bound = conditionLowerBound(a * a.transpose());
    EXPECT_LE(bound, kappa * (1 + 1e-9));
    EXPECT_GE(bound, 1);
  }
  // Rank-deficient: singular.
  MatrixXd r(3, 3);
  r << 1, 1, 0, 1, 1, 0, 0, 0, 1;
  EXPECT_EQ(conditionLowerBound(r), kSingularCondition);
}

TEST(JudgeWindow, UniformSeenMatchesTheSvdFromEitherSide) {
  std::mt19937_64 rng(5);
  std::normal_distribution<double> n(0, 1);
  for (int P : {4, 9, 30}) {  // fewer and more frames than the 9 lit cells
    MatrixXd ln = MatrixXd::Zero(12, P);  // 3 unlit rows, which must not count
    for (int i = 0; i < 9; ++i)
      for (int p = 0; p < P; ++p) ln(i, p) = n(rng);
    const WindowJudgement j = judgeWindow(ln, allFrames(P));
    EXPECT_NEAR(j.uniformSeen, uniformSeenBySvd(ln.topRows(9)), 1e-9) << "P = " << P;
    // Given ln lnᵀ (the recovery's window Gram), the same judgement without the product.
    const MatrixXd gram = ln * ln.transpose();
    const WindowJudgement g = judgeWindow(ln, allFrames(P), &gram);
    EXPECT_NEAR(g.uniformSeen, j.uniformSeen, 1e-12) << "P = " << P;
    EXPECT_NEAR(g.condition, j.condition, 1e-9 * j.condition) << "P = " << P;
    // Positive light always shows its mean: uniform light is almost entirely seen.
    const MatrixXd positive = ln.array().abs().matrix();
    EXPECT_GT(judgeWindow(positive, allFrames(P)).uniformSeen, 0.8) << "P = " << P;
  }
}

TEST(JudgeWindow, ZeroMeanPatternsLeaveUniformLightUnseenAndRepeatsAddNothing) {
  // Frames orthogonal to the uniform light over the window: none of it is seen.
  MatrixXd ln(4, 3);
  ln << 1, 1, 0,  //
      -1, 1, 0,   //
      1, -1, 1,   //
      -1, -1, -1;
  EXPECT_LT(judgeWindow(ln, allFrames(3)).uniformSeen, 1e-12);
  // A repeated frame: its Gram is singular, judged on the distinct frames it is not.
  MatrixXd twice(4, 4);
  twice << ln, ln.col(0);
  EXPECT_EQ(judgeWindow(twice, allFrames(4)).condition, kSingularCondition);
  EXPECT_LT(judgeWindow(twice, {0, 1, 2}).condition, 10);
  // No lit cell, or no frame: singular, nothing seen.
  EXPECT_EQ(judgeWindow(MatrixXd::Zero(4, 3), allFrames(3)).condition, kSingularCondition);
  EXPECT_EQ(judgeWindow(ln, {}).uniformSeen, 0);
}

TEST(SaturationLevel, FindsAClipAndNothingInUnclippedData) {
  const int P = 10, H = 4, W = 5, C = 3;
  std::vector<float> y(std::size_t(P) * H * W * C);
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<float> u(0.1f, 0.9f);
  for (float& v : y) v = u(rng);
  ConstStackView view(y.data(), P, H, W, C);
  const float inf = std::numeric_limits<float>::infinity();
  EXPECT_EQ(saturationLevel(view, kAutoSaturation, "t"), inf);  // continuous data reach their max once
  // 1 % of the values clipped at 0.95: found.
  for (std::size_t i = 0; i < y.size(); i += 100) y[i] = 0.95f;
  EXPECT_EQ(saturationLevel(view, kAutoSaturation, "t"), 0.95f);
  // Non-finite values neither count nor hide the clip.
  y[1] = std::numeric_limits<float>::quiet_NaN();
  y[2] = inf;
  EXPECT_EQ(saturationLevel(view, kAutoSaturation, "t"), 0.95f);
  // A few values at the top are a maximum (a repeated frame, say), not a clip.
  for (std::size_t i = 0; i < y.size(); i += 100) y[i] = 0.5f;
  y[7] = y[8] = y[9] = 0.97f;
  EXPECT_EQ(saturationLevel(view, kAutoSaturation, "t"), inf);
  y[10] = 0.97f;
  EXPECT_EQ(saturationLevel(view, kAutoSaturation, "t"), 0.97f);
  // Given levels pass through; bad ones are refused with the caller's name.
  EXPECT_EQ(saturationLevel(view, 0.8, "t"), 0.8f);
  EXPECT_EQ(saturationLevel(view, std::numeric_limits<double>::infinity(), "t"), inf);
  for (double bad : {0.0, -2.0, std::numeric_limits<double>::quiet_NaN()}) {
    try {
      saturationLevel(view, bad, "recover_x");
      ADD_FAILURE() << "accepted " << bad;
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find("recover_x: saturation"), std::string::npos) << e.what();
    }
  }
  // An all-black stack has no clip at 0.
  std::vector<float> black(y.size(), 0.f);
  EXPECT_EQ(saturationLevel(ConstStackView(black.data(), P, H, W, C), kAutoSaturation, "t"), inf);
}

TEST(GatherObservation, LeavesOutNonFiniteAndSaturatedValuesAndCountsEach) {
  const int P = 6;
  std::vector<float> y = {0.2f, std::numeric_limits<float>::quiet_NaN(), 1.0f, 0.7f, 1.5f,
                          -std::numeric_limits<float>::infinity()};
  ConstStackView view(y.data(), P, 1, 1, 1);
  VectorXd out;
  std::vector<char> usable;
  const ObservationGaps gaps = gatherObservation(view, 0, 0, 0, 1.0f, out, usable);
  EXPECT_EQ(gaps.nonFinite, 2);
  EXPECT_EQ(gaps.saturated, 2);  // 1.0 (at the level) and 1.5
  EXPECT_EQ(usable, (std::vector<char>{1, 0, 0, 1, 0, 0}));
  EXPECT_EQ(out[0], double(0.2f));
  EXPECT_EQ(out[3], double(0.7f));
  EXPECT_EQ(out[2], 0.0);
  EXPECT_FALSE(gatherObservation(view, 0, 0, 0, 0.1f, out, usable).saturated == 0);
}

TEST(DistinctFrameIndices, FirstOfEachRepeat) {
  std::vector<float> l = {1, 2, 3, 4, 1, 2, 5, 6, 3, 4};  // frames of 2 values
  ConstStackView view(l.data(), 5, 1, 2, 1);
  EXPECT_EQ(distinctFrameIndices(view), (std::vector<int>{0, 1, 3}));
  EXPECT_EQ(distinctFrames(view), 3);
}
