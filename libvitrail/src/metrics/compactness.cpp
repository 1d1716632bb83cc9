// SPDX-License-Identifier: Apache-2.0
#include "vitrail/metrics/compactness.h"

#include <algorithm>
#include <cmath>
#include <mutex>
#include <vector>

#include "vitrail/model/parallel.h"

namespace vitrail {

namespace {

void checkThreshold(double t) {
  require(t >= 0 && t < 1, "compactness: threshold must be in [0, 1), got ", t);
}

// Runs `rowShare(x, y, c, outside, total) -> counted` over every pixel and channel and gathers the result.
template <class RowFn>
Compactness gather(const Ltm& ltm, int threads, RowFn rowShare) {
  const BandGeometry& g = ltm.geometry();
  const int W = g.camera().width, H = g.camera().height, C = ltm.channels();
  Compactness out;
  out.perPixel = Image(H, W, C);
  out.rows = std::int64_t(W) * H * C;
  std::vector<double> outsideRow(H, 0.0), totalRow(H, 0.0), shareRow(H, 0.0);
  std::vector<std::int64_t> emptyRow(H, 0);
  parallelFor(0, H, resolveThreads(threads), [&](std::int64_t y, int) {
    for (int x = 0; x < W; ++x)
      for (int c = 0; c < C; ++c) {
        double outside = 0, total = 0;
        const bool counted = rowShare(x, int(y), c, outside, total);
        const double share = total > 0 ? std::clamp(outside / total, 0.0, 1.0) : 0.0;
        out.perPixel.at(int(y), x, c) = float(share);
        outsideRow[y] += outside;
        totalRow[y] += total;
        if (total > 0 && counted) shareRow[y] += share;
        else ++emptyRow[y];
      }
  });
  double outside = 0, total = 0, shares = 0;
  for (int y = 0; y < H; ++y) {
    outside += outsideRow[y];
    total += totalRow[y];
    shares += shareRow[y];
    out.emptyRows += emptyRow[y];
  }
  const std::int64_t nonEmpty = out.rows - out.emptyRows;
  out.mean = nonEmpty > 0 ? shares / double(nonEmpty) : 0.0;
  out.energyWeighted = total > 0 ? outside / total : 0.0;
  return out;
}

}  // namespace

Compactness compactness(const Ltm& in, const CompactnessOptions& opt) {
  checkThreshold(opt.threshold);
  const Ltm decoded = in.kind() == LtmKind::Coded ? in.decode() : Ltm();
  const Ltm& ltm = in.kind() == LtmKind::Coded ? decoded : in;
  require(!ltm.band().empty(), "compactness: the LTM is empty");
  const int w = ltm.geometry().window(), nu = w * w, S = ltm.slots();
  return gather(ltm, opt.threads, [&](int x, int y, int c, double& outside, double& total) {
    thread_local std::vector<float> kept;
    kept.resize(nu);
    const float* row = ltm.weights(x, y, c);
    for (int s = 0; s < S; ++s) {
      const float* ltf = row + std::size_t(s) * nu;
      double energy = 0, inside = 0;
      for (int m = 0; m < nu; ++m) energy += double(ltf[m]) * ltf[m];
      if (!(energy > 0)) continue;
      largestComponent(ltf, w, opt.threshold, opt.connectivity, kept.data());
      for (int m = 0; m < nu; ++m) inside += double(kept[m]) * kept[m];
      total += energy;
      outside += std::max(0.0, energy - inside);
    }
    return true;
  });
}

Compactness compactness(const Ltm& inE, const Ltm& inT, const CompactnessOptions& opt) {
  checkThreshold(opt.threshold);
  const Ltm decE = inE.kind() == LtmKind::Coded ? inE.decode() : Ltm();
  const Ltm decT = inT.kind() == LtmKind::Coded ? inT.decode() : Ltm();
  const Ltm& E = inE.kind() == LtmKind::Coded ? decE : inE;
  const Ltm& T = inT.kind() == LtmKind::Coded ? decT : inT;
  const BandGeometry &a = E.geometry(), &b = T.geometry();
  require(a.sameMap(b),
          "compactness: the estimate and the truth have different geometries: ", a.describe(), " vs ", b.describe());
  require(E.channels() == T.channels(), "compactness: channel counts differ (estimate ", E.channels(), ", truth ",
          T.channels(), ")");
  // A per-channel truth embeds in the coupled form as its diagonal slots (slot c of channel c).
  const bool embed = E.coupling() == Coupling::Coupled && T.coupling() == Coupling::PerChannel;
  require(E.coupling() == T.coupling() || embed,
          "compactness: the estimate is per-channel but the truth is colour-coupled");
  require(!E.band().empty(), "compactness: the LTM is empty");
  const int we = a.window(), wt = b.window(), w = std::max(we, wt), S = E.slots();
  const int oe = (w - we) / 2, ot = (w - wt) / 2;
  return gather(E, opt.threads, [&](int x, int y, int c, double& outside, double& total) {
    const float* re = E.weights(x, y, c);
    const float* rt = T.weights(x, y, c);
    bool truthHasSupport = false;
    for (int s = 0; s < S; ++s) {
      const float* te = re + std::size_t(s) * we * we;
      const int st = embed ? 0 : s;
      const bool off = embed && s != c;  // off-diagonal slots of an embedded per-channel truth: no support
      const float* tt = rt + std::size_t(st) * wt * wt;
      float peak = 0;
      if (!off)
        for (int m = 0; m < wt * wt; ++m) peak = std::max(peak, tt[m]);
      const double cut = opt.threshold * peak;
      truthHasSupport |= peak > 0;
      for (int i = 0; i < we; ++i)
        for (int j = 0; j < we; ++j) {
          const double v = te[i * we + j], e = v * v;
          if (!(e > 0)) continue;
          total += e;
          const int ti = i + oe - ot, tj = j + oe - ot;
          const bool inTruth = ti >= 0 && tj >= 0 && ti < wt && tj < wt;
          const bool supported = inTruth && peak > 0 && tt[ti * wt + tj] >= cut;
          if (!supported) outside += e;
        }
    }
    return truthHasSupport;
  });
}

}  // namespace vitrail
