// SPDX-License-Identifier: Apache-2.0
#include "light_planes.h"

#include <algorithm>

#include "vitrail/model/error.h"
#include "vitrail/model/parallel.h"

namespace vitrail::detail {

void padLight(ConstImageView light, int pad, PaddedLight& out) {
  out.pad = pad;
  out.stride = light.width + 2 * pad;
  out.rows = light.height + 2 * pad;
  out.channels = light.channels;
  out.data.assign(out.planeSize() * light.channels, 0.f);
  for (int c = 0; c < light.channels; ++c) {
    float* dst = out.data.data() + out.planeSize() * c;
    for (int v = 0; v < light.height; ++v) {
      const float* src = light.pixel(v, 0) + c;
      float* row = dst + std::size_t(v + pad) * out.stride + pad;
      for (int u = 0; u < light.width; ++u) row[u] = src[std::size_t(u) * light.channels];
    }
  }
}

void checkLight(const BandGeometry& g, int channels, ConstImageView light, const char* who) {
  require(light.data != nullptr || light.count() == 0, who, ": light has no data");
  require(light.width == g.light().width && light.height == g.light().height, who, ": light is ", light.width,
          "x", light.height, " but the LTM's light plane is ", g.light().width, "x", g.light().height);
  require(light.channels == channels || light.channels == 1, who, ": light has ", light.channels,
          " channel(s); expected ", channels, " or 1");
}

int frameThreads(double macs, int threads) {
  constexpr double kMinMacs = 2.5e5;
  return std::max(1, std::min(resolveThreads(threads), int(macs / kMinMacs)));
}

}  // namespace vitrail::detail
