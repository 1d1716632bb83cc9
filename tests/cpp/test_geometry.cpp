// Geometry conventions of docs/conventions.md ("Geometry"): mapping, anchors, structural zeros.
#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <utility>
#include <vector>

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

namespace {
// Exact floor((x + 1/2) W_l / W_c) for the default map, re-derived without floating point.
int exactAnchor(int x, int wc, int wl) { return int(((2L * x + 1) * wl) / (2L * wc)); }
}  // namespace

TEST(BandGeometry, DefaultAnchorIsExactForManySizePairs) {
  // Integer and non-integer ratios both ways, equal sizes, 1-pixel planes, primes, the Rose
  // window's 7360 x 4912 camera over a 1920 x 986 light plane (rows sampled).
  const std::vector<std::pair<Size2, Size2>> pairs = {
      {{7, 5}, {3, 11}}, {{3, 11}, {7, 5}}, {{5, 5}, {5, 5}},   {{1, 1}, {1, 1}},      {{1, 1}, {9, 4}},
      {{9, 4}, {1, 1}},  {{13, 17}, {5, 3}}, {{4, 3}, {10, 9}}, {{31, 29}, {37, 23}}, {{512, 512}, {128, 128}},
      {{64, 48}, {1920, 986}}};
  for (const auto& [cam, light] : pairs) {
    const BandGeometry g(cam, light, 3);
    for (int y = 0; y < cam.height; ++y)
      for (int x = 0; x < cam.width; ++x) {
        const Anchor a = g.anchor(x, y);
        ASSERT_EQ(a.x, exactAnchor(x, cam.width, light.width)) << g.describe() << " x=" << x;
        ASSERT_EQ(a.y, exactAnchor(y, cam.height, light.height)) << g.describe() << " y=" << y;
        ASSERT_TRUE(a.x >= 0 && a.x < light.width && a.y >= 0 && a.y < light.height);
      }
  }
  const BandGeometry rose({7360, 4912}, {1920, 986}, 9);
  for (int x : {0, 1, 2, 3, 4, 1839, 1840, 3679, 3680, 7358, 7359}) {
    EXPECT_EQ(rose.anchor(x, 0).x, exactAnchor(x, 7360, 1920)) << x;
    // Floating point agrees too (the quotient is correctly rounded, so its floor is exact).
    EXPECT_EQ(rose.anchor(x, 0).x, int(std::floor((x + 0.5) * 1920 / 7360.0))) << x;
  }
  for (int y : {0, 2490, 2491, 4911}) EXPECT_EQ(rose.anchor(0, y).y, exactAnchor(y, 4912, 986)) << y;
}

TEST(BandGeometry, AnchorRowEqualsAnchorForEveryRunAndMap) {
  // The stepped default map against the divided one (ratios both ways, the Rose window's row), and
  // the generic path (affine) against anchor(); runs starting mid-row; a run leaving the camera throws.
  std::vector<BandGeometry> gs = {BandGeometry({7, 5}, {3, 11}, 3),     BandGeometry({3, 11}, {7, 5}, 3),
                                  BandGeometry({1, 1}, {9, 4}, 3),      BandGeometry({31, 29}, {37, 23}, 5),
                                  BandGeometry({7360, 3}, {1920, 2}, 9), BandGeometry({13, 17}, {5, 3}, 3)};
  gs.push_back(BandGeometry({31, 29}, {37, 23}, 5, Affine2{{0.75, 0.1, 0.375, -0.2, 1.5, 4.5}}));
  for (const BandGeometry& g : gs) {
    const int W = g.camera().width;
    std::vector<Anchor> row(std::size_t(W) + 1);
    for (int y = 0; y < g.camera().height; ++y)
      for (int x0 : {0, 1, W / 3, W - 1}) {
        const int n = W - x0;
        g.anchorRow(y, x0, n, row.data());
        for (int i = 0; i < n; ++i) ASSERT_EQ(row[i], g.anchor(x0 + i, y)) << g.describe() << " x=" << x0 + i << " y=" << y;
      }
    EXPECT_THROW(g.anchorRow(0, 1, W, row.data()), OutOfRange);
    EXPECT_THROW(g.anchorRow(g.camera().height, 0, 1, row.data()), OutOfRange);
  }
}

TEST(BandGeometry, AnchorRunsWhenCameraFinerAndSpreadsWhenCoarser) {
  const BandGeometry fine({12, 4}, {3, 1}, 3);
  for (int x = 0; x < 12; ++x) EXPECT_EQ(fine.anchor(x, 0).x, x / 4);
  const BandGeometry coarse({3, 2}, {12, 10}, 3);
  EXPECT_EQ(coarse.anchor(0, 0), (Anchor{2, 2}));
  EXPECT_EQ(coarse.anchor(1, 1), (Anchor{6, 7}));
  EXPECT_EQ(coarse.anchor(2, 1), (Anchor{10, 7}));
}

TEST(BandGeometry, AffineAnchorIsFloorOfMappedCentre) {
  // Dyadic coefficients: every mapped centre is exact, many on integers.
  const std::vector<Affine2> maps = {Affine2{{1, 0, 0, 0, 1, 0}},       Affine2{{1, 0, 2.5, 0, 1, -1.25}},
                                     Affine2{{1, 0, 3, 0, 1, -2}},      Affine2{{0.5, 0, 0, 0, 2, 0}},
                                     Affine2{{0.75, 0, 0.375, 0, 1.5, -0.5}}, Affine2{{0, 1, 0.25, -1, 0, 9}},
                                     Affine2{{-1, 0, 8, 0, 1, 0}}};
  for (const Affine2& m : maps) {
    const BandGeometry g({8, 9}, {10, 7}, 3, m);
    EXPECT_TRUE(g.hasAffine());
    EXPECT_EQ(g.mapping(), m);
    for (int y = 0; y < 9; ++y)
      for (int x = 0; x < 8; ++x) {
        const double u = m.m[0] * (x + 0.5) + m.m[1] * (y + 0.5) + m.m[2];
        const double v = m.m[3] * (x + 0.5) + m.m[4] * (y + 0.5) + m.m[5];
        const Anchor a = g.anchor(x, y);
        ASSERT_EQ(a.x, int(std::floor(u))) << g.describe() << " (" << x << ", " << y << ")";
        ASSERT_EQ(a.y, int(std::floor(v))) << g.describe() << " (" << x << ", " << y << ")";
        const auto p = g.lightPosition(x, y);
        EXPECT_DOUBLE_EQ(p[0], u);
        EXPECT_DOUBLE_EQ(p[1], v);
      }
  }
}

TEST(BandGeometry, DefaultMappingIsTheScaling) {
  const BandGeometry g({7, 5}, {3, 11}, 3);
  EXPECT_FALSE(g.hasAffine());
  const Affine2 m = g.mapping();
  EXPECT_DOUBLE_EQ(m.m[0], 3.0 / 7);
  EXPECT_DOUBLE_EQ(m.m[4], 11.0 / 5);
  EXPECT_EQ(m.m[1], 0);
  EXPECT_EQ(m.m[2], 0);
  EXPECT_EQ(m.m[3], 0);
  EXPECT_EQ(m.m[5], 0);
  const auto p = g.lightPosition(6, 4);
  EXPECT_DOUBLE_EQ(p[0], 6.5 * 3 / 7);
  EXPECT_DOUBLE_EQ(p[1], 4.5 * 11 / 5);
}

TEST(BandGeometry, CellsLightIndicesAndInsideAgreeAtBorders) {
  for (const BandGeometry& g : {BandGeometry({6, 4}, {6, 4}, 5), BandGeometry({7, 5}, {3, 11}, 3),
                                BandGeometry({5, 4}, {3, 2}, 7), BandGeometry({9, 7}, {5, 4}, 1),
                                BandGeometry({6, 6}, {5, 5}, 3, Affine2{{1, 0, -4, 0, 1, 3}})}) {
    const int w = g.window(), h = (w - 1) / 2;
    EXPECT_EQ(g.halfWindow(), h);
    EXPECT_EQ(g.nu(), w * w);
    for (int y = 0; y < g.camera().height; ++y)
      for (int x = 0; x < g.camera().width; ++x) {
        const Anchor a = g.anchor(x, y);
        for (int i = 0; i < w; ++i)
          for (int j = 0; j < w; ++j) {
            const auto c = g.cell(a, i, j);
            ASSERT_EQ(c[0], a.x - h + j);  // column
            ASSERT_EQ(c[1], a.y - h + i);  // row
            const bool in = c[0] >= 0 && c[1] >= 0 && c[0] < g.light().width && c[1] < g.light().height;
            ASSERT_EQ(g.cellInside(a, i, j), in) << g.describe() << " pixel " << x << "," << y;
            ASSERT_EQ(g.lightIndex(a, i, j), in ? std::int64_t(c[1]) * g.light().width + c[0] : -1);
          }
      }
  }
  // The corner pixel of equal 6x4 planes with w = 5 keeps a 3x3 quarter of its window.
  const BandGeometry g({6, 4}, {6, 4}, 5);
  int inside = 0;
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j) inside += g.cellInside(g.anchor(0, 0), i, j);
  EXPECT_EQ(inside, 9);
  EXPECT_FALSE(g.cellInside(g.anchor(5, 3), 4, 4));
  EXPECT_TRUE(g.cellInside(g.anchor(5, 3), 2, 2));
}

TEST(BandGeometry, WindowOneIsTheAnchor) {
  const BandGeometry g({9, 7}, {5, 4}, 1);
  EXPECT_EQ(g.nu(), 1);
  EXPECT_EQ(g.halfWindow(), 0);
  for (int y = 0; y < 7; ++y)
    for (int x = 0; x < 9; ++x) {
      const Anchor a = g.anchor(x, y);
      EXPECT_TRUE(g.cellInside(a, 0, 0));
      EXPECT_EQ(g.lightIndex(a, 0, 0), std::int64_t(a.y) * 5 + a.x);
    }
}

TEST(BandGeometry, OutOfRangePixelsThrowOutOfRange) {
  const BandGeometry g({7, 5}, {3, 11}, 3);
  for (auto [x, y] : std::vector<std::pair<int, int>>{{-1, 0}, {0, -1}, {7, 0}, {0, 5}, {7, 5}}) {
    try {
      g.anchor(x, y);
      FAIL() << x << "," << y;
    } catch (const OutOfRange& e) {
      EXPECT_NE(std::string(e.what()).find("(" + std::to_string(x) + ", " + std::to_string(y) + ")"),
                std::string::npos)
          << e.what();
    }
  }
  const BandGeometry ga({7, 5}, {3, 11}, 3, Affine2{});
  EXPECT_THROW(ga.anchor(7, 0), OutOfRange);
}

TEST(BandGeometry, RejectsBadArguments) {
  for (int w : {-3, -1, 0, 2, 4, 10}) EXPECT_THROW(BandGeometry({4, 4}, {4, 4}, w), InvalidArgument) << w;
  EXPECT_THROW(BandGeometry({4, 0}, {4, 4}, 3), InvalidArgument);
  EXPECT_THROW(BandGeometry({4, 4}, {0, 4}, 3), InvalidArgument);
  EXPECT_THROW(BandGeometry({4, 4}, {4, -1}, 3), InvalidArgument);
  EXPECT_THROW(BandGeometry({4, 4}, {4, 4}, 3, Affine2{{1, 0, std::nan(""), 0, 1, 0}}), InvalidArgument);
  EXPECT_THROW(BandGeometry({4, 4}, {4, 4}, 3, Affine2{{1, 0, 0, 0, HUGE_VAL, 0}}), InvalidArgument);
  EXPECT_THROW(BandGeometry({1 << 21, 1 << 20}, {4, 4}, 3), InvalidArgument);  // 2^41 camera pixels
  try {
    BandGeometry({4, 4}, {4, 4}, 6);
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("got 6"), std::string::npos) << e.what();
  }
  EXPECT_THROW(BandGeometry({4, 4}, {4, 4}, 3).withWindow(2), InvalidArgument);
}

TEST(BandGeometry, EqualityWithWindowAndDescribe) {
  const BandGeometry g({7, 5}, {3, 11}, 3);
  EXPECT_EQ(g, BandGeometry({7, 5}, {3, 11}, 3));
  EXPECT_NE(g, BandGeometry({7, 5}, {3, 11}, 5));
  EXPECT_NE(g, BandGeometry({5, 7}, {3, 11}, 3));
  EXPECT_NE(g, BandGeometry({7, 5}, {11, 3}, 3));
  EXPECT_NE(g, BandGeometry({7, 5}, {3, 11}, 3, g.mapping()));  // explicit map differs from default
  const BandGeometry g9 = g.withWindow(9);
  EXPECT_EQ(g9.window(), 9);
  EXPECT_EQ(g9.camera(), g.camera());
  EXPECT_EQ(g9.light(), g.light());
  EXPECT_FALSE(g9.hasAffine());
  const BandGeometry ga({7, 5}, {3, 11}, 3, Affine2{{0.5, 0, 1, 0, 2, -1}});
  EXPECT_EQ(ga.withWindow(5).mapping(), ga.mapping());
  EXPECT_TRUE(ga.withWindow(5).hasAffine());
  EXPECT_EQ(g.describe(), "BandGeometry(camera=7x5, light=3x11, window=3)");
  EXPECT_NE(ga.describe().find("affine=[0.5, 0, 1, 0, 2, -1]"), std::string::npos) << ga.describe();
  EXPECT_EQ(g.cameraPixels(), 35);
  EXPECT_EQ(g.lightPixels(), 33);
}
