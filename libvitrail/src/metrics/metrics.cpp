// SPDX-License-Identifier: Apache-2.0
#include "vitrail/metrics/metrics.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace vitrail {

namespace {
double snrBanded(const Ltm& truth, const Ltm& estimate);
}

double snr(const Ltm& truthIn, const Ltm& estimateIn) {
  // Coded LTMs are compared through their decoded bands.
  const Ltm truth = truthIn.kind() == LtmKind::Coded ? truthIn.decode() : Ltm();
  const Ltm estimate = estimateIn.kind() == LtmKind::Coded ? estimateIn.decode() : Ltm();
  const Ltm& T = truthIn.kind() == LtmKind::Coded ? truth : truthIn;
  const Ltm& E = estimateIn.kind() == LtmKind::Coded ? estimate : estimateIn;
  return snrBanded(T, E);
}

namespace {
double snrBanded(const Ltm& truth, const Ltm& estimate) {
  const BandGeometry &a = truth.geometry(), &b = estimate.geometry();
  require(a.sameMap(b),
          "snr: the LTMs have different geometries: ", a.describe(), " vs ", b.describe());
  require(truth.channels() == estimate.channels(), "snr: channel counts differ (", truth.channels(), " vs ",
          estimate.channels(), ")");
  require(truth.coupling() == estimate.coupling(), "snr: one LTM is colour-coupled and the other is not");
  const int wa = a.window(), wb = b.window(), w = std::max(wa, wb);
  const int S = truth.slots();
  double signal = 0, error = 0;
  for (int y = 0; y < a.camera().height; ++y)
    for (int x = 0; x < a.camera().width; ++x)
      for (int c = 0; c < truth.channels(); ++c) {
        const float* ta = truth.weights(x, y, c);
        const float* tb = estimate.weights(x, y, c);
        for (int s = 0; s < S; ++s)
          for (int i = 0; i < w; ++i)
            for (int j = 0; j < w; ++j) {
              auto value = [&](const float* t, int wt) -> double {
                const int o = (w - wt) / 2, ii = i - o, jj = j - o;
                if (ii < 0 || jj < 0 || ii >= wt || jj >= wt) return 0.0;
                return t[(s * wt + ii) * wt + jj];
              };
              const double va = value(ta, wa), vb = value(tb, wb);
              signal += va * va;
              error += (va - vb) * (va - vb);
            }
      }
  if (error == 0) return std::numeric_limits<double>::infinity();
  return 10.0 * std::log10(signal / error);
}
}  // namespace

double psnr(ConstImageView image, ConstImageView reference, double peak) {
  require(image.width == reference.width && image.height == reference.height && image.channels == reference.channels,
          "psnr: image is ", image.width, "x", image.height, "x", image.channels, " but reference is ",
          reference.width, "x", reference.height, "x", reference.channels);
  const std::size_t n = reference.count();
  require(n > 0, "psnr: empty reference image");
  if (peak <= 0) {
    peak = 0;
    for (std::size_t i = 0; i < n; ++i) peak = std::max(peak, double(reference.data[i]));
  }
  double se = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const double d = double(image.data[i]) - double(reference.data[i]);
    se += d * d;
  }
  if (se == 0) return std::numeric_limits<double>::infinity();
  return 10.0 * std::log10(peak * peak / (se / double(n)));
}

}  // namespace vitrail
