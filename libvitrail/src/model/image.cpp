// SPDX-License-Identifier: Apache-2.0
#include "vitrail/model/image.h"

#include <algorithm>

#include "vitrail/model/parallel.h"

namespace vitrail {

void packRgba(ConstImageView rgb, const float* alpha, ImageView out, bool bottomUp, int threads) {
  require(rgb.channels == 3 && out.channels == 4 && out.height == rgb.height && out.width == rgb.width,
          "pack_rgba: expected rgb (H, W, 3) and out (H, W, 4) of one size, got rgb (", rgb.height, ", ", rgb.width,
          ", ", rgb.channels, ") and out (", out.height, ", ", out.width, ", ", out.channels, ")");
  require(alpha != nullptr && rgb.data != nullptr && out.data != nullptr, "pack_rgba: null data");
  // Rows in blocks: the work per row is tiny, a task per row would cost more than the copy.
  const int rowsPerTask = 64;
  parallelFor(0, (rgb.height + rowsPerTask - 1) / rowsPerTask, threads, [&](std::int64_t t, int) {
    const int y0 = int(t) * rowsPerTask, y1 = std::min(rgb.height, y0 + rowsPerTask);
    for (int y = y0; y < y1; ++y) {
      const float* s = rgb.pixel(y, 0);
      const float* a = alpha + std::size_t(y) * rgb.width;
      float* d = out.pixel(bottomUp ? rgb.height - 1 - y : y, 0);
      for (int x = 0; x < rgb.width; ++x, s += 3, d += 4) {
        d[0] = s[0];
        d[1] = s[1];
        d[2] = s[2];
        d[3] = a[x];
      }
    }
  });
}

}  // namespace vitrail
