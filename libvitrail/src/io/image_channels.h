// SPDX-License-Identifier: Apache-2.0
// Internal to libvitrail: the channel names both image back ends (image_io.cpp through
// OpenImageIO, image_io_exr.cpp through OpenEXR) give an image they write.
#pragma once

#include <string>
#include <vector>

namespace vitrail::io_detail {

/// Y, YA, RGB, RGBA, else c0, c1, ...
inline std::vector<std::string> channelNamesFor(int c) {
  switch (c) {
    case 1: return {"Y"};
    case 2: return {"Y", "A"};
    case 3: return {"R", "G", "B"};
    case 4: return {"R", "G", "B", "A"};
    default: {
      std::vector<std::string> n;
      for (int i = 0; i < c; ++i) n.push_back("c" + std::to_string(i));
      return n;
    }
  }
}

}  // namespace vitrail::io_detail
