// SPDX-License-Identifier: Apache-2.0
#include "vitrail/recovery/screening.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <set>

#include "vitrail/model/error.h"

namespace vitrail {

namespace {

constexpr double kLuma[3] = {0.2126, 0.7152, 0.0722};

double pixelLuminance(const float* px, int C) {
  if (C == 3) return kLuma[0] * px[0] + kLuma[1] * px[1] + kLuma[2] * px[2];
  double s = 0;
  for (int c = 0; c < C; ++c) s += px[c];
  return s / C;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  const std::size_t k = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + std::ptrdiff_t(k), v.end());
  const double hi = v[k];
  if (v.size() % 2) return hi;
  return 0.5 * (hi + *std::max_element(v.begin(), v.begin() + std::ptrdiff_t(k)));
}

struct FrameStats {
  double mean = 0, peak = 0, saturated = 0;
};

// Mean and peak luminance of a frame and its saturated fraction; non-finite values (missing
// observations) are left out when `skipMissing`, refused otherwise.
FrameStats frameStats(ConstStackView s, int p, double clipLevel, bool skipMissing, const char* what) {
  // Compared as stored: a value clipped to the level is float(level), which may be below the
  // double (numpy's np.minimum(Y, clip) on float32 data gives exactly that).
  const float clip = clipLevel >= double(std::numeric_limits<float>::max()) ? std::numeric_limits<float>::infinity()
                                                                           : float(clipLevel);
  FrameStats st;
  std::int64_t count = 0, total = 0, sat = 0;
  for (int y = 0; y < s.height; ++y)
    for (int x = 0; x < s.width; ++x) {
      const float* px = &s.at(p, y, x, 0);
      bool finite = true;
      for (int c = 0; c < s.channels; ++c) {
        finite &= std::isfinite(px[c]);
        if (!std::isfinite(px[c]) && !skipMissing)
          throw InvalidArgument(detail::concat("screen_frames: ", what, " frame ", p, " pixel (x=", x, ", y=", y,
                                               ") channel ", c, " is not finite (", px[c], ")"));
        if (clip > 0 && std::isfinite(px[c])) {
          ++total;
          sat += px[c] >= clip;
        }
      }
      if (!finite) continue;
      const double l = pixelLuminance(px, s.channels);
      st.mean += l;
      st.peak = std::max(st.peak, l);
      ++count;
    }
  st.mean = count ? st.mean / double(count) : 0.0;
  st.saturated = total ? double(sat) / double(total) : 0.0;
  return st;
}

}  // namespace

ScreeningReport screenFrames(ConstStackView L, const ScreeningOptions& o, ConstStackView Y) {
  require(L.data != nullptr && L.count >= 1 && L.height >= 1 && L.width >= 1 && L.channels >= 1,
          "screen_frames: the illumination stack is empty");
  const bool withY = Y.data != nullptr;
  if (withY)
    require(Y.count == L.count, "screen_frames: ", L.count, " illumination frames but ", Y.count, " observations");
  require(o.darkFraction >= 0 && std::isfinite(o.darkFraction), "screen_frames: dark_fraction must be >= 0, got ",
          o.darkFraction);
  require(o.lightClip >= 0 && o.observationClip >= 0, "screen_frames: clip levels must be >= 0 (0 = no test)");
  require(o.maxSaturated >= 0 && o.maxSaturated <= 1, "screen_frames: max_saturated must be in [0, 1], got ",
          o.maxSaturated);
  require(o.maxPeakToMean > 1, "screen_frames: max_peak_to_mean must be > 1, got ", o.maxPeakToMean);
  require(o.duplicateTolerance >= 0, "screen_frames: duplicate_tolerance must be >= 0, got ", o.duplicateTolerance);
  const int P = L.count;
  std::set<int> keep, reject;
  for (int p : o.keep) {
    require(p >= 0 && p < P, "screen_frames: override keep index ", p, " is out of range [0, ", P, ")");
    keep.insert(p);
  }
  for (int p : o.reject) {
    require(p >= 0 && p < P, "screen_frames: override reject index ", p, " is out of range [0, ", P, ")");
    require(!keep.count(p), "screen_frames: frame ", p, " is listed both to keep and to reject");
    reject.insert(p);
  }

  ScreeningReport rep;
  rep.frames.resize(P);
  std::vector<FrameStats> ls(P), ys(P);
  for (int p = 0; p < P; ++p) {
    ls[p] = frameStats(L, p, o.lightClip, false, "illumination");
    if (withY) ys[p] = frameStats(Y, p, o.observationClip, true, "observation");
  }
  std::vector<double> means(P), ymeans(P), logPeak;
  for (int p = 0; p < P; ++p) {
    means[p] = ls[p].mean;
    ymeans[p] = ys[p].mean;
  }
  rep.medianLuminance = median(means);
  const double ymed = withY ? median(ymeans) : 0.0;
  for (int p = 0; p < P; ++p) {
    FrameScreening& f = rep.frames[p];
    f.index = p;
    f.brightness = rep.medianLuminance > 0 ? ls[p].mean / rep.medianLuminance : 0.0;
    f.saturation = ls[p].saturated;
    f.peakToMean = ls[p].mean > 0 ? ls[p].peak / ls[p].mean : 0.0;
    if (withY) {
      f.observationBrightness = ymed > 0 ? ys[p].mean / ymed : 0.0;
      f.observationSaturation = ys[p].saturated;
    }
    if (f.peakToMean > 0) logPeak.push_back(std::log(f.peakToMean));
  }
  // Robust spread of log(peak-to-mean): the ensemble's ordinary frames set the scale.
  const double centre = median(logPeak);
  std::vector<double> dev;
  for (double v : logPeak) dev.push_back(std::abs(v - centre));
  const double mad = std::max(1.4826 * median(dev), 1e-3);

  std::vector<int> keptSoFar;
  for (int p = 0; p < P; ++p) {
    FrameScreening& f = rep.frames[p];
    f.peakScore = f.peakToMean > 0 ? (std::log(f.peakToMean) - centre) / mad : 0.0;
    std::string why;
    if (f.brightness < o.darkFraction || (withY && f.observationBrightness < o.darkFraction))
      why = "dark";
    else if ((o.lightClip > 0 && f.saturation > o.maxSaturated) ||
             (withY && o.observationClip > 0 && f.observationSaturation > o.maxSaturated))
      why = "saturated";
    else if (f.peakToMean > o.maxPeakToMean)
      why = "sun_behind";
    else if (o.duplicateTolerance > 0) {
      // Brightness-normalised RMS distance to the earlier kept frames.
      double best = std::numeric_limits<double>::infinity();
      int bestIndex = -1;
      const std::size_t n = L.frameStride();
      const float* a = L.data + std::size_t(p) * n;
      for (int q : keptSoFar) {
        const float* b = L.data + std::size_t(q) * n;
        const double sa = 1.0 / std::max(ls[p].mean, 1e-30), sb = 1.0 / std::max(ls[q].mean, 1e-30);
        double d2 = 0, r2 = 0;
        for (std::size_t i = 0; i < n; ++i) {
          const double u = a[i] * sa, v = b[i] * sb;
          d2 += (u - v) * (u - v);
          r2 += v * v;
        }
        const double d = r2 > 0 ? std::sqrt(d2 / r2) : 0.0;
        if (d < best) {
          best = d;
          bestIndex = q;
        }
      }
      if (bestIndex >= 0) {
        f.duplicateDistance = best;
        if (best < o.duplicateTolerance) {
          why = "duplicate";
          f.duplicateOf = bestIndex;
        }
      }
    }
    f.keep = why.empty();
    f.reason = why;
    if (keep.count(p) && !f.keep) {
      f.keep = true;
      f.reason = "kept by user: " + why;
    } else if (reject.count(p)) {
      f.keep = false;
      f.reason = why.empty() ? "rejected by user" : "rejected by user: " + why;
    }
    if (f.keep) keptSoFar.push_back(p);
    (f.keep ? rep.kept : rep.rejected).push_back(p);
  }
  return rep;
}

}  // namespace vitrail
