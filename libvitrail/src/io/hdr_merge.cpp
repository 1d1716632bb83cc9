// SPDX-License-Identifier: Apache-2.0
#include "vitrail/io/hdr_merge.h"

#include <algorithm>
#include <cmath>

#include "vitrail/model/error.h"

namespace vitrail {

void validate(const HdrMergeOptions& o) {
  require(std::isfinite(o.clip) && o.clip > 0, "HDR merge: clip must be a positive number, got ", o.clip);
  require(std::isfinite(o.saturation) && o.saturation > 0 && o.saturation <= 1,
          "HDR merge: saturation must be in (0, 1] (a fraction of clip), got ", o.saturation);
  require(std::isfinite(o.knee) && o.knee > 0 && o.knee < o.saturation,
          "HDR merge: knee must be in (0, saturation = ", o.saturation, "), got ", o.knee);
  require(std::isfinite(o.shotNoise) && o.shotNoise >= 0, "HDR merge: shot_noise must be >= 0, got ", o.shotNoise);
  require(std::isfinite(o.readNoise) && o.readNoise >= 0, "HDR merge: read_noise must be >= 0, got ", o.readNoise);
}

namespace {

void checkInputs(const std::vector<ConstImageView>& stored, const std::vector<ConstImageView>& linear,
                 const std::vector<double>& exposures, const HdrMergeOptions& o) {
  validate(o);
  require(!stored.empty(), "HDR merge: no images");
  require(exposures.size() == stored.size(), "HDR merge: ", stored.size(), " image(s) but ", exposures.size(),
          " exposure(s)");
  require(linear.size() == stored.size(), "HDR merge: ", stored.size(), " stored image(s) but ", linear.size(),
          " linear image(s)");
  const ConstImageView& a = stored[0];
  for (std::size_t i = 0; i < stored.size(); ++i) {
    for (const ConstImageView* v : {&stored[i], &linear[i]})
      require(v->height == a.height && v->width == a.width && v->channels == a.channels, "HDR merge: image ", i,
              " is (", v->height, ", ", v->width, ", ", v->channels, "), image 0 is (", a.height, ", ", a.width, ", ",
              a.channels, ")");
    require(std::isfinite(exposures[i]) && exposures[i] > 0, "HDR merge: exposure ", i,
            " must be a positive finite number, got ", exposures[i]);
  }
  require(a.channels >= 1, "HDR merge: images have no channels");
}

}  // namespace

std::int64_t mergeBracketsInto(const std::vector<ConstImageView>& stored, const std::vector<ConstImageView>& linear,
                               const std::vector<double>& exposures, const HdrMergeOptions& o, ImageView out) {
  checkInputs(stored, linear, exposures, o);
  const ConstImageView& a = stored[0];
  require(out.height == a.height && out.width == a.width && out.channels == a.channels, "HDR merge: output is (",
          out.height, ", ", out.width, ", ", out.channels, "), the images are (", a.height, ", ", a.width, ", ",
          a.channels, ")");
  const std::size_t n = stored.size();
  const int C = a.channels;
  const double knee = o.knee * o.clip, top = o.saturation * o.clip;
  const double read2 = o.readNoise * o.readNoise;
  const std::size_t shortest = std::size_t(std::min_element(exposures.begin(), exposures.end()) - exposures.begin());
  std::vector<double> hat(n), sumHl(C), sumHt(C), sumW(C), sumWx(C);
  std::int64_t saturated = 0;
  for (int y = 0; y < a.height; ++y)
    for (int x = 0; x < a.width; ++x) {
      bool any = false;
      for (std::size_t i = 0; i < n; ++i) {
        const float* v = stored[i].pixel(y, x);
        const float* l = linear[i].pixel(y, x);
        double m = -INFINITY;
        bool finite = true;
        for (int c = 0; c < C; ++c) {
          finite = finite && std::isfinite(v[c]) && std::isfinite(l[c]);
          m = std::max(m, double(v[c]));
        }
        double h = 0;
        if (finite && m < top) {
          if (m <= knee) {
            h = 1;
          } else {
            const double s = (top - m) / (top - knee);
            h = s * s * (3 - 2 * s);
          }
        }
        hat[i] = h;
        any = any || h > 0;
      }
      float* dst = out.pixel(y, x);
      if (!any) {
        // Saturated everywhere: the shortest exposure's value is the best (clipped) lower bound.
        const float* l = linear[shortest].pixel(y, x);
        for (int c = 0; c < C; ++c) dst[c] = float(double(l[c]) / exposures[shortest]);
        ++saturated;
        continue;
      }
      std::fill(sumHl.begin(), sumHl.end(), 0.0);
      std::fill(sumHt.begin(), sumHt.end(), 0.0);
      for (std::size_t i = 0; i < n; ++i) {
        if (hat[i] == 0) continue;
        const float* l = linear[i].pixel(y, x);
        for (int c = 0; c < C; ++c) {
          sumHl[c] += hat[i] * l[c];
          sumHt[c] += hat[i] * exposures[i];
        }
      }
      std::fill(sumW.begin(), sumW.end(), 0.0);
      std::fill(sumWx.begin(), sumWx.end(), 0.0);
      for (std::size_t i = 0; i < n; ++i) {
        if (hat[i] == 0) continue;
        const float* l = linear[i].pixel(y, x);
        const double t = exposures[i];
        for (int c = 0; c < C; ++c) {
          const double first = std::max(sumHl[c] / sumHt[c], 0.0);
          const double variance = std::max(o.shotNoise * t * first + read2, 1e-30);
          const double w = hat[i] * t * t / variance;
          sumW[c] += w;
          sumWx[c] += w * (double(l[c]) / t);
        }
      }
      for (int c = 0; c < C; ++c) dst[c] = float(sumWx[c] / sumW[c]);
    }
  return saturated;
}

HdrMergeResult mergeBrackets(const std::vector<ConstImageView>& stored, const std::vector<ConstImageView>& linear,
                             const std::vector<double>& exposures, const HdrMergeOptions& options) {
  checkInputs(stored, linear, exposures, options);
  HdrMergeResult r;
  r.image = Image(stored[0].height, stored[0].width, stored[0].channels);
  r.saturatedPixels = mergeBracketsInto(stored, linear, exposures, options, r.image.view());
  return r;
}

HdrMergeResult mergeBrackets(const std::vector<ConstImageView>& images, const std::vector<double>& exposures,
                             const HdrMergeOptions& options) {
  return mergeBrackets(images, images, exposures, options);
}

}  // namespace vitrail
