// Geometry conventions of DESIGN.md: mapping, anchors, structural zeros.
#include <gtest/gtest.h>

#include <cmath>

#include "vitrail/model/geometry.h"

using namespace vitrail;

TEST(BandGeometry, DefaultMappingMatchesConvention) {
  BandGeometry g({128, 96}, {64, 40}, 9);
  for (int y = 0; y < 96; ++y)
    for (int x = 0; x < 128; ++x) {
      const Anchor a = g.anchor(x, y);
      EXPECT_EQ(a.x, int(std::floor((x + 0.5) * 64 / 128.0)));
      EXPECT_EQ(a.y, int(std::floor((y + 0.5) * 40 / 96.0)));
    }
}

TEST(BandGeometry, RejectsEvenOrNonPositiveWindow) {
  EXPECT_THROW(BandGeometry({4, 4}, {4, 4}, 4), InvalidArgument);
  EXPECT_THROW(BandGeometry({4, 4}, {4, 4}, 0), InvalidArgument);
  EXPECT_THROW(BandGeometry({0, 4}, {4, 4}, 3), InvalidArgument);
}
