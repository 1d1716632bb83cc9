// SPDX-License-Identifier: Apache-2.0
#include "vitrail/recovery/baselines.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <mutex>
#include <vector>

#include "vitrail/recovery/banded.h"
#include "vitrail/recovery/windows.h"
#include "vitrail/solvers/l1ball.h"
#include "vitrail/solvers/nnls.h"

namespace vitrail {

const char* lambdaRuleName(LambdaRule rule) { return rule == LambdaRule::Fixed ? "fixed" : "relative"; }

LambdaRule lambdaRuleFromName(const std::string& name) {
  for (LambdaRule r : {LambdaRule::Relative, LambdaRule::Fixed})
    if (name == lambdaRuleName(r)) return r;
  throw InvalidArgument("lambda_rule must be 'relative' or 'fixed', got '" + name + "'");
}

namespace {

struct RunStats {
  std::atomic<std::int64_t> grams{0}, solves{0}, failures{0}, missing{0}, saturated{0}, iterations{0}, maxIterations{0};
  double maxKkt = 0;
  float saturation = std::numeric_limits<float>::infinity();  // the level applied
};

// The per-pixel loop shared by both baselines (the same traversal as eq. 7): windows grouped
// by anchor, one Gram per window and light plane, a masked Gram for pixels with missing frames.
// `Solver` provides setGram(G, fit, window), solve(b, x, warm) -> SolverInfo, kktViolation(),
// tolerance() and iterations().
template <class Solver, class Make>
void solvePerPixel(ConstStackView Y, const LightSeries& light, const BandGeometry& g, int threads,
                   const Progress& callback, bool warmStart, const char* who, Ltm& ltm, RunStats& stats, Make make) {
  const WindowGroups groups(g);
  const int P = Y.count, C = Y.channels, nu = g.nu();
  std::mutex kktMutex;
  ProgressTracker progress(g.cameraPixels(), callback);

  struct Workspace {
    WindowFit fit;
    Solver solver, scratch;
    Eigen::VectorXd y, b, x;
    std::vector<Eigen::VectorXd> previous;  // last solution per channel, in window-cell order
    std::vector<char> usable;
  };
  const int nthreads = resolveThreads(threads);
  std::vector<Workspace> ws;
  ws.reserve(nthreads);
  for (int t = 0; t < nthreads; ++t) ws.push_back(Workspace{WindowFit{}, make(), make(), {}, {}, {}, {}, {}});
  for (auto& w : ws) {
    w.fit.reserve(nu, P);
    w.y.resize(P);
    w.previous.assign(C, Eigen::VectorXd::Zero(nu));
    w.usable.resize(P);
  }

  parallelFor(0, groups.rowCount(), nthreads, [&](std::int64_t row, int t) {
    if (progress.cancelled()) return;
    Workspace& w = ws[t];
    for (auto& p : w.previous) p.setZero();
    double localKkt = 0;
    std::int64_t pixelsDone = 0;
    for (const WindowGroup& grp : groups.row(row)) {
      pixelsDone += grp.count;
      w.fit.setWindow(g, grp.anchor);
      const int n = w.fit.size();
      if (n == 0) continue;  // the whole window is off the light plane: the row stays zero
      for (int plane = 0; plane < light.planes(); ++plane) {
        w.fit.gatherLight(light, plane);
        w.solver.setGram(w.fit.gram(), w.fit, g.window());
        ++stats.grams;
        for (int k = 0; k < grp.count; ++k) {
          const std::int64_t pix = groups.pixel(grp, k);
          const int px = int(pix % g.camera().width), py = int(pix / g.camera().width);
          for (int c = 0; c < C; ++c) {
            if (light.planeOf(c) != plane) continue;
            const ObservationGaps gaps = gatherObservation(Y, px, py, c, stats.saturation, w.y, w.usable);
            Solver* solver = &w.solver;
            if (gaps.any()) {
              stats.missing += gaps.nonFinite > 0;
              stats.saturated += gaps.saturated;
              // Leave the missing frames out of this pixel's fit only.
              w.fit.maskedGram(w.usable);
              w.scratch.setGram(w.fit.maskedGramMatrix(), w.fit, g.window());
              solver = &w.scratch;
            }
            w.fit.project(w.y, w.b);
            w.fit.fromCells(w.previous[c], w.x);
            const SolverInfo info = solver->solve(w.b, w.x, warmStart);
            ++stats.solves;
            stats.iterations += solver->iterations();
            std::int64_t seen = stats.maxIterations.load();
            while (solver->iterations() > seen && !stats.maxIterations.compare_exchange_weak(seen, solver->iterations())) {
            }
            // A solve counts as failed unless it says so *and* its certificate agrees.
            if (info != SolverInfo::Success || !(solver->kktViolation() <= solver->tolerance())) ++stats.failures;
            localKkt = std::max(localKkt, solver->kktViolation());
            w.fit.toCells(w.x, w.previous[c]);
            w.fit.scatter(w.x, ltm.weights(px, py, c));
          }
        }
      }
    }
    progress.advance(pixelsDone);
    std::lock_guard<std::mutex> lock(kktMutex);
    stats.maxKkt = std::max(stats.maxKkt, localKkt);
  });
  progress.finish();
  progress.throwIfCancelled(who);
}

void checkLambda(LambdaRule rule, double lambda, const char* who) {
  require(std::isfinite(lambda) && lambda >= 0, who, ": lambda must be finite and >= 0, got ", lambda);
  if (rule == LambdaRule::Relative)
    require(lambda <= 1, who, ": a relative lambda is a fraction of lambda_max and must be in [0, 1], got ", lambda,
            " (lambda >= 1 zeroes every pixel)");
}

void describeRun(Ltm& ltm, const RunStats& s, const char* method, LambdaRule rule, double lambda, ConstStackView Y,
                 double saturationOption, int distinct, int nu, const char* who) {
  const int P = Y.count;
  describeSaturation(ltm, Y, s.saturation, saturationOption, s.saturated.load());
  Metadata& md = ltm.metadata();
  md["method"] = std::string(method);
  md["lambda_rule"] = std::string(rule == LambdaRule::Relative ? "relative-to-lambda-max" : "fixed");
  md["lambda"] = lambda;
  md["patterns"] = std::int64_t(P);
  md["window"] = std::int64_t(ltm.geometry().window());
  md["underdetermined"] = std::int64_t(distinct <= nu);
  md["distinct_frames"] = std::int64_t(distinct);
  md["grams"] = s.grams.load();
  md["solves"] = s.solves.load();
  md["solver_failures"] = s.failures.load();
  md["max_kkt_violation"] = s.maxKkt;
  md["pixels_missing_frames"] = s.missing.load();
  if (distinct <= nu)
    addWarning(ltm, detail::concat(who, ": under-determined: P = ", P, " patterns",
                                   distinct < P ? detail::concat(" (", distinct, " distinct)") : std::string(), " for nu = ", nu,
                                   " unknowns per window; the penalty alone chooses among the many fits. "
                                   "Use more patterns or a dictionary (eq. 10)."));
  if (s.failures.load() > 0)
    addWarning(ltm, detail::concat(who, ": ", s.failures.load(),
                                   " pixel-channel solve(s) did not reach the KKT tolerance (results are feasible; "
                                   "see max_kkt_violation)"));
  if (s.missing.load() > 0)
    addWarning(ltm, detail::concat(who, ": ", s.missing.load(),
                                   " pixel-channel(s) had non-finite observations; those frames were skipped"));
}

// ℓ1–ℓ2 with τ ≥ 0: the penalised form of the l1-ball solver on the window Gram. (NNLS with
// b − λ1 is the same problem, but b − λ1 leaves the range of a rank-deficient G (P ≤ ν), where
// Lawson–Hanson's skipping of dependent columns is no longer exact; the l1-ball solver's
// degenerate-basis exchanges are.)
class L1L2Pixel {
 public:
  explicit L1L2Pixel(const L1L2RecoveryOptions& opt) : opt_(&opt) { solver_.setTolerance(opt.tolerance); }
  void setGram(const Eigen::MatrixXd& G, const WindowFit&, int) { solver_.compute(G, 1); }
  SolverInfo solve(const Eigen::VectorXd& b, Eigen::VectorXd& x, bool warm) {
    const double lambdaMax = std::max(0.0, b.maxCoeff());
    const double lambda = opt_->lambdaRule == LambdaRule::Relative ? opt_->lambda * lambdaMax : opt_->lambda;
    return solver_.solvePenalized(b, lambda, x, warm);
  }
  double kktViolation() const { return solver_.kktViolation(); }
  double tolerance() const { return opt_->tolerance; }
  int iterations() const { return solver_.iterations(); }

 private:
  const L1L2RecoveryOptions* opt_;
  L1BallSolver solver_;
};

// Non-negative group lasso: FISTA with adaptive restart and a Newton polish on the support.
class GroupLassoPixel {
 public:
  explicit GroupLassoPixel(const BlockSparseRecoveryOptions& opt) : opt_(&opt) {}

  void setGram(const Eigen::MatrixXd& G, const WindowFit& fit, int w) {
    G_ = G;
    const int n = int(G.rows());
    maxDiag_ = n ? G.diagonal().maxCoeff() : 0.0;
    lipschitz_ = n ? Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd>(G, Eigen::EigenvaluesOnly).eigenvalues().maxCoeff()
                   : 0.0;
    // Blocks of block × block window cells, tiled from the top-left corner of the window.
    const int bs = opt_->block, perRow = (w + bs - 1) / bs;
    groupOf_.resize(n);
    std::vector<int> id(std::size_t(perRow) * perRow, -1);
    members_.clear();
    for (int k = 0; k < n; ++k) {
      const int cell = fit.cell(k), i = cell / w, j = cell % w;
      int& gid = id[std::size_t(i / bs) * perRow + j / bs];
      if (gid < 0) {
        gid = int(members_.size());
        members_.emplace_back();
      }
      members_[gid].push_back(k);
      groupOf_[k] = gid;
    }
    weight_.resize(members_.size());
    for (std::size_t gi = 0; gi < members_.size(); ++gi) weight_[gi] = std::sqrt(double(members_[gi].size()));
  }

  SolverInfo solve(const Eigen::VectorXd& b, Eigen::VectorXd& x, bool warm) {
    const int n = int(b.size());
    iterations_ = 0;
    kkt_ = 0;
    double lambdaMax = 0;
    for (std::size_t gi = 0; gi < members_.size(); ++gi) {
      double s = 0;
      for (int k : members_[gi]) s += b[k] > 0 ? b[k] * b[k] : 0.0;
      lambdaMax = std::max(lambdaMax, std::sqrt(s) / weight_[gi]);
    }
    lambda_ = opt_->lambdaRule == LambdaRule::Relative ? opt_->lambda * lambdaMax : opt_->lambda;
    if (!warm) x.setZero(n);
    x = x.cwiseMax(0.0);
    if (!x.allFinite()) x.setZero(n);
    // No positive correlation (dark pixel, black light) or a penalty that zeroes every block.
    if (lambdaMax <= 0 || lipschitz_ <= 0 || lambda_ >= lambdaMax) {
      x.setZero(n);
      return finish(b, x, true);
    }
    const double step = 1.0 / lipschitz_;
    Eigen::VectorXd z = x, xPrev = x, grad(n), v(n);
    double theta = 1;
    for (int it = 1; it <= opt_->maxIterations; ++it) {
      iterations_ = it;
      grad.noalias() = G_ * z;
      grad -= b;
      v = z - step * grad;
      xPrev = x;
      prox(v, step * lambda_, x);
      // Gradient-based adaptive restart (O'Donoghue & Candès): drop momentum when it points uphill.
      if ((z - x).dot(x - xPrev) > 0) {
        theta = 1;
        z = x;
      } else {
        const double next = 0.5 * (1 + std::sqrt(1 + 4 * theta * theta));
        z = x + ((theta - 1) / next) * (x - xPrev);
        theta = next;
      }
      if (it % 25 == 0 && kktOf(b, x) <= opt_->tolerance) return finish(b, x, true);
      if (it % 100 == 0 && polish(b, x)) {
        if (kktOf(b, x) <= opt_->tolerance) return finish(b, x, true);
        z = x;  // continue from the polished point without momentum
        theta = 1;
      }
    }
    return finish(b, x, kktOf(b, x) <= opt_->tolerance);
  }

  double kktViolation() const { return kkt_; }
  double tolerance() const { return opt_->tolerance; }
  int iterations() const { return iterations_; }

 private:
  SolverInfo finish(const Eigen::VectorXd& b, const Eigen::VectorXd& x, bool ok) {
    kkt_ = kktOf(b, x);
    return ok ? SolverInfo::Success : SolverInfo::NoConvergence;
  }

  // prox of t λ Σ w_g ||x_g|| + indicator(x ≥ 0): clip at zero, then shrink each block.
  void prox(const Eigen::VectorXd& v, double tl, Eigen::VectorXd& out) const {
    out = v.cwiseMax(0.0);
    for (std::size_t gi = 0; gi < members_.size(); ++gi) {
      double s = 0;
      for (int k : members_[gi]) s += out[k] * out[k];
      const double norm = std::sqrt(s), shrink = norm > tl * weight_[gi] ? 1 - tl * weight_[gi] / norm : 0.0;
      for (int k : members_[gi]) out[k] *= shrink;
    }
  }

  double objective(const Eigen::VectorXd& b, const Eigen::VectorXd& x) const {
    double pen = 0;
    for (std::size_t gi = 0; gi < members_.size(); ++gi) {
      double s = 0;
      for (int k : members_[gi]) s += x[k] * x[k];
      pen += weight_[gi] * std::sqrt(s);
    }
    return 0.5 * x.dot(G_ * x) - b.dot(x) + lambda_ * pen;
  }

  // Worst KKT violation (see the header), relative to max(||b||∞, max G_ii ||x||∞).
  double kktOf(const Eigen::VectorXd& b, const Eigen::VectorXd& x) {
    const Eigen::VectorXd g = G_ * x - b;
    double worst = 0;
    for (std::size_t gi = 0; gi < members_.size(); ++gi) {
      const double lg = lambda_ * weight_[gi];
      double s = 0;
      for (int k : members_[gi]) s += x[k] * x[k];
      const double norm = std::sqrt(s);
      if (norm > 0) {
        for (int k : members_[gi])
          worst = std::max(worst, x[k] > 0 ? std::abs(g[k] + lg * x[k] / norm) : std::max(0.0, -g[k]));
      } else {
        double neg = 0;
        for (int k : members_[gi]) neg += g[k] < 0 ? g[k] * g[k] : 0.0;
        worst = std::max(worst, std::sqrt(neg) - lg);
      }
    }
    const double scale = std::max({b.cwiseAbs().maxCoeff(), maxDiag_ * x.cwiseAbs().maxCoeff(), 1e-300});
    return std::max(0.0, worst) / scale;
  }

  // Damped Newton on the current support (x_i > 0), where the objective is smooth. Returns
  // whether it moved x (always to a feasible point of lower objective).
  bool polish(const Eigen::VectorXd& b, Eigen::VectorXd& x) {
    std::vector<int> F;
    for (int k = 0; k < int(x.size()); ++k)
      if (x[k] > 0) F.push_back(k);
    const int f = int(F.size());
    if (f == 0) return false;
    bool moved = false;
    Eigen::MatrixXd H(f, f);
    Eigen::VectorXd gF(f), d(f), trial;
    std::vector<double> norms(members_.size());
    for (int newton = 0; newton < 20; ++newton) {
      for (std::size_t gi = 0; gi < members_.size(); ++gi) {
        double s = 0;
        for (int k : members_[gi]) s += x[k] * x[k];
        norms[gi] = std::sqrt(s);
      }
      const Eigen::VectorXd g = G_ * x - b;
      for (int a = 0; a < f; ++a) {
        const int ka = F[a], ga = groupOf_[ka];
        const double lg = lambda_ * weight_[ga], na = norms[ga];
        gF[a] = g[ka] + lg * x[ka] / na;
        for (int c = 0; c < f; ++c) {
          const int kc = F[c];
          double h = G_(ka, kc);
          if (groupOf_[kc] == ga) h += lg / na * ((ka == kc ? 1.0 : 0.0) - x[ka] * x[kc] / (na * na));
          H(a, c) = h;
        }
      }
      const double scale = std::max({b.cwiseAbs().maxCoeff(), maxDiag_ * x.cwiseAbs().maxCoeff(), 1e-300});
      if (gF.cwiseAbs().maxCoeff() <= 0.1 * opt_->tolerance * scale) break;
      H.diagonal().array() += 1e-12 * std::max(maxDiag_, 1e-300);
      d = H.ldlt().solve(-gF);
      if (!d.allFinite() || gF.dot(d) >= 0) break;
      // Largest step that keeps the support positive; stop at the boundary (FISTA takes over).
      double alpha = 1;
      int blocking = -1;
      for (int a = 0; a < f; ++a)
        if (d[a] < 0 && -x[F[a]] / d[a] < alpha) alpha = -x[F[a]] / d[a], blocking = a;
      const double f0 = objective(b, x), slope = gF.dot(d);
      bool accepted = false;
      for (int halving = 0; halving < 40; ++halving) {
        trial = x;
        for (int a = 0; a < f; ++a) trial[F[a]] = std::max(0.0, x[F[a]] + alpha * d[a]);
        if (blocking >= 0 && halving == 0) trial[F[blocking]] = 0;
        if (objective(b, trial) <= f0 + 1e-4 * alpha * slope) {
          accepted = true;
          break;
        }
        alpha *= 0.5;
        blocking = -1;
      }
      if (!accepted) break;
      x = trial;
      moved = true;
      if (blocking >= 0) break;  // the support changed
    }
    return moved;
  }

  const BlockSparseRecoveryOptions* opt_;
  Eigen::MatrixXd G_;
  double maxDiag_ = 0, lipschitz_ = 0, lambda_ = 0, kkt_ = 0;
  int iterations_ = 0;
  std::vector<int> groupOf_;
  std::vector<std::vector<int>> members_;
  std::vector<double> weight_;
};

}  // namespace

Ltm recoverL1L2(ConstStackView Y, ConstStackView L, const BandGeometry& g, const L1L2RecoveryOptions& opt) {
  const char* who = "recover_l1l2";
  checkAcquisition(Y, L, g, who);
  checkLambda(opt.lambdaRule, opt.lambda, who);
  require(opt.tolerance > 0 && opt.tolerance < 1, who, ": tolerance must be in (0, 1), got ", opt.tolerance);
  const LightSeries light(L, who);
  Ltm ltm = Ltm::zeros(g, Y.channels);
  RunStats stats;
  stats.saturation = saturationLevel(Y, opt.saturation, who);
  solvePerPixel<L1L2Pixel>(Y, light, g, opt.threads, opt.progress, opt.warmStart, who, ltm, stats,
                           [&] { return L1L2Pixel(opt); });
  describeRun(ltm, stats, "l1l2-nonneg", opt.lambdaRule, opt.lambda, Y, opt.saturation, distinctFrames(L), g.nu(), who);
  return ltm;
}

Ltm recoverBlockSparse(ConstStackView Y, ConstStackView L, const BandGeometry& g,
                       const BlockSparseRecoveryOptions& opt) {
  const char* who = "recover_block_sparse";
  checkAcquisition(Y, L, g, who);
  checkLambda(opt.lambdaRule, opt.lambda, who);
  require(opt.block >= 1 && opt.block <= g.window(), who, ": block must be in [1, window = ", g.window(), "], got ",
          opt.block);
  require(opt.tolerance > 0 && opt.tolerance < 1, who, ": tolerance must be in (0, 1), got ", opt.tolerance);
  require(opt.maxIterations >= 1, who, ": max_iterations must be >= 1, got ", opt.maxIterations);
  const LightSeries light(L, who);
  Ltm ltm = Ltm::zeros(g, Y.channels);
  RunStats stats;
  stats.saturation = saturationLevel(Y, opt.saturation, who);
  solvePerPixel<GroupLassoPixel>(Y, light, g, opt.threads, opt.progress, opt.warmStart, who, ltm, stats,
                                 [&] { return GroupLassoPixel(opt); });
  describeRun(ltm, stats, "block-sparse-nonneg", opt.lambdaRule, opt.lambda, Y, opt.saturation, distinctFrames(L), g.nu(),
              who);
  Metadata& md = ltm.metadata();
  md["block"] = std::int64_t(opt.block);
  md["iterations"] = stats.iterations.load();
  md["max_iterations_used"] = stats.maxIterations.load();
  return ltm;
}

}  // namespace vitrail
