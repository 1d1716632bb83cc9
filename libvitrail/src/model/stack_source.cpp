// SPDX-License-Identifier: Apache-2.0
#include "vitrail/model/stack_source.h"

#include <algorithm>
#include <cstring>

#include "vitrail/model/parallel.h"

namespace vitrail {

void MemoryStackSource::read(int frame, const Region& region, ImageView out) const {
  if (frame < 0 || frame >= stack_.count)
    throw OutOfRange(detail::concat("MemoryStackSource: frame ", frame, " out of range [0, ", stack_.count, ")"));
  require(out.width == region.width && out.height == region.height && out.channels == stack_.channels,
          "MemoryStackSource: output is (", out.height, ", ", out.width, ", ", out.channels, "), region needs (",
          region.height, ", ", region.width, ", ", stack_.channels, ")");
  const int C = stack_.channels;
  const ConstImageView image = stack_.frame(frame);
  for (int r = 0; r < region.height; ++r) {
    float* dst = out.pixel(r, 0);
    std::fill(dst, dst + std::size_t(region.width) * C, 0.f);
    const int y = region.y + r;
    if (y < 0 || y >= image.height) continue;
    const int x0 = std::max(region.x, 0), x1 = std::min(region.x + region.width, image.width);
    if (x1 <= x0) continue;
    std::memcpy(dst + std::size_t(x0 - region.x) * C, image.pixel(y, x0), sizeof(float) * std::size_t(x1 - x0) * C);
  }
}

std::string MemoryStackSource::describe(int frame) const { return detail::concat("frame ", frame); }

ImageStack readRegion(const StackSource& source, const Region& region, int threads) {
  require(region.width >= 0 && region.height >= 0, "readRegion: negative region size (", region.width, ", ",
          region.height, ")");
  ImageStack out(source.frames(), region.height, region.width, source.channels());
  const StackView view = out.view();
  parallelFor(0, source.frames(), threads, [&](std::int64_t p, int) { source.read(int(p), region, view.frame(int(p))); });
  return out;
}

}  // namespace vitrail
