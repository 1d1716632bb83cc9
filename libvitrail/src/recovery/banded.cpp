// SPDX-License-Identifier: Apache-2.0
#include "vitrail/recovery/banded.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <mutex>

#include "vitrail/model/checksum.h"
#include "vitrail/recovery/windows.h"
#include "vitrail/solvers/nnls.h"

namespace vitrail {

void checkAcquisition(ConstStackView Y, ConstStackView L, const BandGeometry& g, const char* who) {
  require(Y.count >= 1, who, ": no observations (P = 0)");
  require(Y.count == L.count, who, ": ", Y.count, " observation(s) but ", L.count,
          " illumination(s); each observation needs its illumination");
  require(Y.width == g.camera().width && Y.height == g.camera().height, who, ": observations are ", Y.width, "x",
          Y.height, " (W x H) but the geometry's camera is ", g.camera().width, "x", g.camera().height);
  require(L.width == g.light().width && L.height == g.light().height, who, ": illuminations are ", L.width, "x",
          L.height, " (W x H) but the geometry's light plane is ", g.light().width, "x", g.light().height);
  require(Y.channels >= 1, who, ": observations have no channel");
  require(L.channels == Y.channels || L.channels == 1, who, ": illuminations have ", L.channels,
          " channel(s) and observations ", Y.channels, "; they must match, or the light must have 1 (white)");
  const std::size_t values = std::size_t(L.count) * L.frameStride();
  require(std::any_of(L.data, L.data + values, [](float v) { return v != 0.f; }), who, ": every illumination is zero (",
          L.count, " frame(s)): no light reached the glass, so nothing can be recovered");
}

std::vector<int> distinctFrameIndices(ConstStackView L) {
  const std::size_t n = L.frameStride();
  std::vector<std::uint64_t> hash(L.count);
  for (int p = 0; p < L.count; ++p) hash[p] = fnv1a(L.data + p * n, n * sizeof(float));
  std::vector<int> distinct;
  for (int p = 0; p < L.count; ++p) {
    bool repeat = false;
    for (int q : distinct) {
      if (hash[q] == hash[p] && std::equal(L.data + p * n, L.data + (p + 1) * n, L.data + q * n)) {
        repeat = true;
        break;
      }
    }
    if (!repeat) distinct.push_back(p);
  }
  return distinct;
}

int distinctFrames(ConstStackView L) { return int(distinctFrameIndices(L).size()); }

float saturationLevel(ConstStackView Y, double option, const char* who) {
  require(option == kAutoSaturation || option > 0, who, ": saturation must be a positive level, +inf (none) or ",
          "auto, got ", option);
  if (option != kAutoSaturation) return option >= double(std::numeric_limits<float>::max())
                                            ? std::numeric_limits<float>::infinity()
                                            : float(option);
  const std::size_t values = std::size_t(Y.count) * Y.frameStride();
  float top = -std::numeric_limits<float>::infinity();
  std::size_t atTop = 0, finite = 0;
  for (std::size_t i = 0; i < values; ++i) {
    const float v = Y.data[i];
    if (!std::isfinite(v)) continue;
    ++finite;
    if (v > top) {
      top = v;
      atTop = 1;
    } else if (v == top) {
      ++atTop;
    }
  }
  const bool clipped = top > 0 && atTop >= 4 && double(atTop) >= 1e-3 * double(finite);
  return clipped ? top : std::numeric_limits<float>::infinity();
}

void addWarning(Ltm& ltm, const std::string& text) {
  auto it = ltm.metadata().find("warning");
  if (it == ltm.metadata().end() || !std::holds_alternative<std::string>(it->second))
    ltm.metadata()["warning"] = text;
  else
    std::get<std::string>(it->second) += "\n" + text;
}

void describeSaturation(Ltm& ltm, ConstStackView Y, float level, double option, std::int64_t saturated) {
  Metadata& md = ltm.metadata();
  md["saturated_observations"] = saturated;
  if (!std::isfinite(level)) return;
  md["saturation_level"] = double(level);
  if (saturated == 0) return;
  const double share = 100.0 * double(saturated) / double(std::max<std::size_t>(1, Y.count * Y.frameStride()));
  addWarning(ltm, detail::concat("saturated: ", saturated, " observation(s) (", share, "%) at or above ", level,
                                 option == kAutoSaturation ? " (found: the stack's maximum, reached that often)"
                                                           : " (the given level)",
                                 " were left out of their pixels' fits; pass saturation=None (+inf) to use them"));
}

Ltm recoverBanded(ConstStackView Y, ConstStackView L, const BandGeometry& g, const BandedRecoveryOptions& opt) {
  checkAcquisition(Y, L, g, "recover_banded");
  const LightSeries light(L, "recover_banded");
  const WindowGroups groups(g);
  const int P = Y.count, C = Y.channels, nu = g.nu();
  const int distinct = distinctFrames(L);  // repeated frames add no information
  const bool underdetermined = distinct <= nu;
  const float saturation = saturationLevel(Y, opt.saturation, "recover_banded");

  // Condition number of L_n above which (7) is exact but useless (recovery/windows.h).
  constexpr double kIllConditioned = kIllConditionedWindow;
  Ltm ltm = Ltm::zeros(g, C);
  std::atomic<std::int64_t> grams{0}, solves{0}, failures{0}, fallbacks{0}, missing{0}, factorisations{0};
  std::atomic<std::int64_t> saturated{0};
  std::atomic<std::int64_t> illConditioned{0};
  double maxKkt = 0, maxCondition = 0;
  std::mutex kktMutex;
  ProgressTracker progress(g.cameraPixels(), opt.progress);

  struct Workspace {
    WindowFit fit;
    NnlsSolver solver, scratch;
    Eigen::VectorXd y, b, x;
    std::vector<Eigen::VectorXd> previous;  // last solution per channel, in window-cell order
    std::vector<char> usable;
  };
  const int nthreads = resolveThreads(opt.threads);
  std::vector<Workspace> ws(nthreads);
  for (auto& w : ws) {
    w.fit.reserve(nu, P);
    w.y.resize(P);
    w.previous.assign(C, Eigen::VectorXd::Zero(nu));
    w.usable.resize(P);
    for (NnlsSolver* s : {&w.solver, &w.scratch}) s->setTolerance(opt.tolerance).setPrimalDual(!underdetermined);
    w.solver.setShareWarmPath(true);  // the windows of one row are alike (reset per row below)
  }

  parallelFor(0, groups.rowCount(), nthreads, [&](std::int64_t row, int t) {
    if (progress.cancelled()) return;
    Workspace& w = ws[t];
    for (auto& p : w.previous) p.setZero();
    w.solver.resetWarmPath();
    double localKkt = 0, localCondition = 0;
    std::int64_t pixelsDone = 0;
    for (const WindowGroup& grp : groups.row(row)) {
      w.fit.setWindow(g, grp.anchor);
      const int n = w.fit.size();
      for (int plane = 0; plane < light.planes(); ++plane) {
        // One Gram per distinct window and light plane, shared by the group's pixels and channels.
        w.fit.gatherLight(light, plane);
        w.solver.compute(w.fit.gram());
        ++grams;
        if (!underdetermined && n > 0) {
          const double kappa = conditionLowerBound(w.fit.gram());
          if (kappa > kIllConditioned) ++illConditioned;
          localCondition = std::max(localCondition, kappa);
        }
        for (int k = 0; k < grp.count; ++k) {
          const std::int64_t pix = groups.pixel(grp, k);
          const int px = int(pix % g.camera().width), py = int(pix / g.camera().width);
          for (int c = 0; c < C; ++c) {
            if (light.planeOf(c) != plane) continue;
            const ObservationGaps gaps = gatherObservation(Y, px, py, c, saturation, w.y, w.usable);
            NnlsSolver* solver = &w.solver;
            if (gaps.any()) {
              missing += gaps.nonFinite > 0;
              saturated += gaps.saturated;
              // Leave the missing frames out of this pixel's fit only.
              w.fit.maskedGram(w.usable);
              w.scratch.compute(w.fit.maskedGramMatrix());
              solver = &w.scratch;
            }
            w.b.resize(n);
            w.fit.project(w.y, w.b);  // b = L_n y (masked frames are zero in y)
            w.x.resize(n);
            w.fit.fromCells(w.previous[c], w.x);
            const SolverInfo info = solver->solve(w.b, w.x, opt.warmStart);
            ++solves;
            factorisations += solver->iterations();
            if (solver->usedFallback()) ++fallbacks;
            if (info != SolverInfo::Success) ++failures;
            localKkt = std::max(localKkt, solver->kktViolation());
            w.fit.toCells(w.x, w.previous[c]);
            float* dst = ltm.weights(px, py, c);
            w.fit.scatter(w.x, dst);
          }
        }
      }
      pixelsDone += grp.count;
    }
    progress.advance(pixelsDone);
    std::lock_guard<std::mutex> lock(kktMutex);
    maxKkt = std::max(maxKkt, localKkt);
    maxCondition = std::max(maxCondition, localCondition);
  });
  progress.finish();
  progress.throwIfCancelled("recover_banded");

  Metadata& md = ltm.metadata();
  md["method"] = std::string("eq7-nnls");
  md["patterns"] = std::int64_t(P);
  md["window"] = std::int64_t(g.window());
  md["underdetermined"] = std::int64_t(underdetermined);
  md["distinct_frames"] = std::int64_t(distinct);
  md["grams"] = grams.load();
  md["solves"] = solves.load();
  md["factorisations"] = factorisations.load();
  md["fallbacks"] = fallbacks.load();
  md["solver_failures"] = failures.load();
  md["max_kkt_violation"] = maxKkt;
  md["pixels_missing_frames"] = missing.load();
  md["light_planes"] = std::int64_t(light.planes());
  describeSaturation(ltm, Y, saturation, opt.saturation, saturated.load());
  if (!underdetermined) {
    md["max_window_condition"] = maxCondition;
    md["ill_conditioned_windows"] = illConditioned.load();
  }
  if (underdetermined)
    addWarning(ltm, detail::concat("under-determined: P = ", P, " patterns",
                                   distinct < P ? detail::concat(" (", distinct, " distinct)") : std::string(),
                                   " for nu = ", nu,
                                   " unknowns per window (eq. 7 needs P > nu); the sparse non-negative "
                                   "solution was returned. Use more patterns or a dictionary (eq. 10)."));
  if (illConditioned.load() > 0)
    addWarning(ltm, detail::concat("ill-conditioned: ", illConditioned.load(), " of ", grams.load(),
                                   " window(s) have cond(L_n) above ", kIllConditioned, " (largest ", maxCondition,
                                   "; 1e+30 = some cell never lit): eq. (7) amplifies noise there. Use a "
                                   "dictionary (eq. 10) or better-conditioned light."));
  if (failures.load() > 0)
    addWarning(ltm, detail::concat(failures.load(), " pixel-channel solve(s) did not reach the KKT tolerance"));
  if (missing.load() > 0)
    addWarning(ltm, detail::concat(missing.load(),
                                   " pixel-channel(s) had non-finite observations; those frames were skipped"));
  return ltm;
}

}  // namespace vitrail
