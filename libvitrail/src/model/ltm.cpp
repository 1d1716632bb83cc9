// SPDX-License-Identifier: Apache-2.0
#include "vitrail/model/ltm.h"

#include <cmath>

namespace vitrail {

Ltm Ltm::zeros(const BandGeometry& geometry, int channels, Coupling coupling) {
  require(channels >= 1, "Ltm: channels must be at least 1, got ", channels);
  Ltm t;
  t.geometry_ = geometry;
  t.channels_ = channels;
  t.coupling_ = coupling;
  t.band_.assign(std::size_t(geometry.cameraPixels()) * channels * t.rowLength(), 0.f);
  return t;
}

Ltm Ltm::fromBand(const BandGeometry& geometry, int channels, std::vector<float> band, Coupling coupling) {
  require(channels >= 1, "Ltm.from_band: channels must be at least 1, got ", channels);
  const int slots = coupling == Coupling::Coupled ? channels : 1;
  const std::size_t expected = std::size_t(geometry.cameraPixels()) * channels * slots * geometry.nu();
  require(band.size() == expected, "Ltm.from_band: band has ", band.size(), " weights, expected ", expected,
          " for ", geometry.describe(), " with ", channels, " channel(s)");
  Ltm t;
  t.geometry_ = geometry;
  t.channels_ = channels;
  t.coupling_ = coupling;
  t.band_ = std::move(band);
  const int w = geometry.window();
  const Size2 cam = geometry.camera();
  for (int y = 0; y < cam.height; ++y)
    for (int x = 0; x < cam.width; ++x) {
      const Anchor a = geometry.anchor(x, y);
      for (int c = 0; c < channels; ++c) {
        const float* row = t.weights(x, y, c);
        for (int s = 0; s < slots; ++s)
          for (int i = 0; i < w; ++i)
            for (int j = 0; j < w; ++j) {
              const float v = row[(s * w + i) * w + j];
              require(std::isfinite(v), "Ltm.from_band: weight at pixel (x=", x, ", y=", y, "), channel ", c,
                      ", cell (", i, ", ", j, ") is not finite (", v, ")");
              require(v == 0.f || geometry.cellInside(a, i, j), "Ltm.from_band: pixel (x=", x, ", y=", y,
                      "), channel ", c, ", cell (", i, ", ", j, ") lies outside the light plane but holds ", v,
                      "; structural zeros must be 0");
            }
      }
    }
  return t;
}

std::int64_t Ltm::nonZeros() const {
  std::int64_t n = 0;
  for (float v : band_) n += v != 0.f;
  return n;
}

void clearStructuralZeros(Ltm& ltm) {
  const BandGeometry& g = ltm.geometry();
  const int w = g.window();
  for (int y = 0; y < g.camera().height; ++y)
    for (int x = 0; x < g.camera().width; ++x) {
      const Anchor a = g.anchor(x, y);
      for (int c = 0; c < ltm.channels(); ++c) {
        float* row = ltm.weights(x, y, c);
        for (int s = 0; s < ltm.slots(); ++s)
          for (int i = 0; i < w; ++i)
            for (int j = 0; j < w; ++j)
              if (!g.cellInside(a, i, j)) row[(s * w + i) * w + j] = 0.f;
      }
    }
}

}  // namespace vitrail
