// SPDX-License-Identifier: Apache-2.0
#include "vitrail/relight/lod.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>

#include "vitrail/relight/relight.h"

namespace vitrail {

namespace {

int floorDiv2(int v) { return v >= 0 ? v / 2 : -((-v + 1) / 2); }
int halfUp(int n) { return (n + 1) / 2; }

// The 2 × 2 block of fine pixels of coarse pixel (X, Y), clipped to the fine camera.
struct Block {
  int x0, y0, x1, y1;  // [x0, x1) × [y0, y1)
  int count() const { return (x1 - x0) * (y1 - y0); }
};
Block blockOf(Size2 fine, int X, int Y) {
  return {2 * X, 2 * Y, std::min(2 * X + 2, fine.width), std::min(2 * Y + 2, fine.height)};
}

}  // namespace

BandGeometry coarsenGeometry(const BandGeometry& g, int window) {
  const Size2 cam{halfUp(g.camera().width), halfUp(g.camera().height)};
  const Size2 light{halfUp(g.light().width), halfUp(g.light().height)};
  const bool even = g.camera().width % 2 == 0 && g.camera().height % 2 == 0 && g.light().width % 2 == 0 &&
                    g.light().height % 2 == 0;
  if (g.mapKind() == MapKind::Homography) {
    // Coarse camera X is fine 2X, coarse light u' is fine u / 2: H' = diag(½, ½, 1) T_l H T_c
    // diag(2, 2, 1), with the crop offsets folded in (the coarse level is a map of its own).
    const auto h = g.homography().m;
    const double ox = g.cameraOffset().x, oy = g.cameraOffset().y;
    const double lx = g.lightOffset().x, ly = g.lightOffset().y;
    std::array<double, 9> t{};  // T_l H T_c, T_c translating camera by (ox, oy), T_l light by (-lx, -ly)
    for (int r = 0; r < 3; ++r) {
      const double a = h[3 * r], b = h[3 * r + 1], c = h[3 * r] * ox + h[3 * r + 1] * oy + h[3 * r + 2];
      t[3 * r] = a, t[3 * r + 1] = b, t[3 * r + 2] = c;
    }
    for (int k = 0; k < 3; ++k) {
      t[k] -= lx * t[6 + k];
      t[3 + k] -= ly * t[6 + k];
    }
    Homography2 hc;
    for (int r = 0; r < 3; ++r) {
      const double s = r < 2 ? 0.5 : 1.0;
      hc.m[3 * r] = s * 2 * t[3 * r];
      hc.m[3 * r + 1] = s * 2 * t[3 * r + 1];
      hc.m[3 * r + 2] = s * t[3 * r + 2];
    }
    return BandGeometry(cam, light, window, hc);
  }
  if (g.mapKind() == MapKind::Dense) {
    // The mean of each 2x2 block's positions that see light (the block's centre is the coarse
    // pixel's), halved; a block that sees none stays NaN.
    const DenseMap& fine = *g.denseMap();
    auto coarse = std::make_shared<DenseMap>();
    coarse->size = cam;
    coarse->uv.assign(std::size_t(cam.area()) * 2, std::numeric_limits<float>::quiet_NaN());
    for (int Y = 0; Y < cam.height; ++Y)
      for (int X = 0; X < cam.width; ++X) {
        const Block b = blockOf(g.camera(), X, Y);
        double su = 0, sv = 0;
        int n = 0;
        for (int y = b.y0; y < b.y1; ++y)
          for (int x = b.x0; x < b.x1; ++x) {
            const float* p = fine.uv.data() + 2 * (std::size_t(y) * g.camera().width + x);
            if (std::isnan(p[0])) continue;
            su += p[0] - g.lightOffset().x, sv += p[1] - g.lightOffset().y, ++n;
          }
        if (n == 0) continue;
        float* q = coarse->uv.data() + 2 * (std::size_t(Y) * cam.width + X);
        q[0] = float(0.5 * su / n), q[1] = float(0.5 * sv / n);
      }
    return BandGeometry(cam, light, window, std::shared_ptr<const DenseMap>(std::move(coarse)));
  }
  if (!g.hasAffine() && even) return BandGeometry(cam, light, window);
  // Fine camera x = 2 X (continuous), fine light u = 2 u': same linear part, offset halved.
  Affine2 a = g.mapping();
  a.m[2] *= 0.5;
  a.m[5] *= 0.5;
  return BandGeometry(cam, light, window, a);
}

int coarsenWindow(const BandGeometry& g) {
  const BandGeometry c = coarsenGeometry(g, 1);
  const int h = g.halfWindow();
  const Size2 lp = g.light();
  int hc = 0;
  for (int Y = 0; Y < c.camera().height; ++Y)
    for (int X = 0; X < c.camera().width; ++X) {
      const Anchor A = c.anchor(X, Y);
      const Block b = blockOf(g.camera(), X, Y);
      for (int y = b.y0; y < b.y1; ++y)
        for (int x = b.x0; x < b.x1; ++x) {
          const Anchor a = g.anchor(x, y);
          // Light cells of the fine window on the plane (others are structural zeros).
          const int u0 = std::max(a.x - h, 0), u1 = std::min(a.x + h, lp.width - 1);
          const int v0 = std::max(a.y - h, 0), v1 = std::min(a.y + h, lp.height - 1);
          if (u0 > u1 || v0 > v1) continue;
          hc = std::max({hc, A.x - floorDiv2(u0), floorDiv2(u1) - A.x, A.y - floorDiv2(v0), floorDiv2(v1) - A.y});
        }
    }
  return 2 * hc + 1;
}

Ltm coarsen(const Ltm& ltm, int threads) {
  const BandGeometry& g = ltm.geometry();
  require(g.camera().width > 1 || g.camera().height > 1, "coarsen: the camera is a single pixel; nothing to pool");
  require(g.light().width > 1 || g.light().height > 1, "coarsen: the light plane is a single pixel; nothing to pool");
  const BandGeometry gc = coarsenGeometry(g, coarsenWindow(g));
  const int C = ltm.channels(), S = ltm.slots(), w = g.window(), nu = g.nu(), wc = gc.window(), hc = gc.halfWindow();
  Ltm out = Ltm::zeros(gc, C, ltm.coupling());
  parallelFor(0, gc.camera().height, threads, [&](std::int64_t YY, int) {
    const int Y = int(YY);
    std::vector<float> row(nu);
    for (int X = 0; X < gc.camera().width; ++X) {
      const Anchor A = gc.anchor(X, Y);
      const Block b = blockOf(g.camera(), X, Y);
      const float scale = 1.f / float(b.count());
      for (int y = b.y0; y < b.y1; ++y)
        for (int x = b.x0; x < b.x1; ++x) {
          const Anchor a = g.anchor(x, y);
          for (int c = 0; c < C; ++c)
            for (int s = 0; s < S; ++s) {
              ltm.decodeRow(x, y, c, s, row.data());
              float* dst = out.weights(X, Y, c) + std::size_t(s) * wc * wc;
              for (int i = 0; i < w; ++i)
                for (int j = 0; j < w; ++j) {
                  const float v = row[i * w + j];
                  if (v == 0.f) continue;
                  const auto m = g.cell(a, i, j);
                  const int ci = floorDiv2(m[1]) - A.y + hc, cj = floorDiv2(m[0]) - A.x + hc;
                  // coarsenWindow holds every on-plane cell; weights off the plane are zero.
                  if (ci < 0 || cj < 0 || ci >= wc || cj >= wc) continue;
                  dst[ci * wc + cj] += v * scale;
                }
            }
        }
    }
  });
  out.metadata() = ltm.metadata();
  out.setColorSpace(ltm.colorSpace());
  std::int64_t level = 0;
  if (auto it = ltm.metadata().find("lod_level"); it != ltm.metadata().end())
    if (const auto* v = std::get_if<std::int64_t>(&it->second)) level = *v;
  out.metadata()["lod_level"] = level + 1;
  out.metadata()["lod_source_window"] = std::int64_t(w);
  return out;
}

Ltm lodLevel(const Ltm& ltm, int level, int threads) {
  require(level >= 0, "Ltm.level: level must be >= 0, got ", level);
  Ltm cur = ltm;
  for (int k = 0; k < level; ++k) cur = coarsen(cur, threads);
  return cur;
}

Image poolLight(ConstImageView light, int level) {
  require(level >= 0, "pool_light: level must be >= 0, got ", level);
  Image cur(light.height, light.width, light.channels);
  std::copy(light.data, light.data + light.count(), cur.data());
  for (int k = 0; k < level; ++k) {
    const int H = halfUp(cur.height()), W = halfUp(cur.width()), C = cur.channels();
    Image next(H, W, C);
    for (int v = 0; v < H; ++v)
      for (int u = 0; u < W; ++u) {
        const int v1 = std::min(2 * v + 2, cur.height()), u1 = std::min(2 * u + 2, cur.width());
        const float n = float((v1 - 2 * v) * (u1 - 2 * u));
        for (int c = 0; c < C; ++c) {
          float acc = 0.f;
          for (int y = 2 * v; y < v1; ++y)
            for (int x = 2 * u; x < u1; ++x) acc += cur.at(y, x, c);
          next.at(v, u, c) = acc / n;
        }
      }
    cur = std::move(next);
  }
  return cur;
}

int chooseLevel(double footprint, int levels, int overrideLevel, double bias) {
  require(levels >= 1, "choose_level: the pyramid needs at least one level, got ", levels);
  require(std::isfinite(bias), "choose_level: bias must be finite, got ", bias);
  if (overrideLevel >= 0) {
    if (overrideLevel >= levels)
      throw OutOfRange(detail::concat("choose_level: override level ", overrideLevel, " but the pyramid has ", levels,
                                      " level(s)"));
    return overrideLevel;
  }
  require(std::isfinite(footprint) && footprint > 0, "choose_level: footprint (screen pixels per LTM pixel) must be "
          "positive and finite, got ", footprint);
  const double lod = std::floor(std::log2(1.0 / footprint) + bias + 1e-9);
  return int(std::clamp(lod, 0.0, double(levels - 1)));
}

LodPyramid LodPyramid::build(const Ltm& ltm, const LodOptions& options) {
  require(options.levels >= 0, "lod_pyramid: levels must be >= 0 (0 = automatic), got ", options.levels);
  resolveThreads(options.threads);
  int levels = options.levels;
  if (levels == 0) {
    levels = 1;
    Size2 cam = ltm.geometry().camera(), light = ltm.geometry().light();
    while (levels < 12) {
      cam = {halfUp(cam.width), halfUp(cam.height)};
      light = {halfUp(light.width), halfUp(light.height)};
      if (std::min(cam.width, cam.height) < 16 || std::min(light.width, light.height) < 4) break;
      ++levels;
    }
  }
  LodPyramid p;
  p.levels_.reserve(levels);
  p.levels_.push_back(ltm);
  ProgressTracker tracker(levels, options.progress);
  tracker.advance(1);
  for (int k = 1; k < levels; ++k) {
    tracker.throwIfCancelled("lod_pyramid");
    p.levels_.push_back(coarsen(p.levels_.back(), options.threads));
    tracker.advance(1);
  }
  tracker.finish();
  tracker.throwIfCancelled("lod_pyramid");
  return p;
}

const Ltm& LodPyramid::level(int k) const {
  if (k < 0 || k >= levels())
    throw OutOfRange(detail::concat("LodPyramid: level ", k, " but the pyramid has ", levels(), " level(s)"));
  return levels_[std::size_t(k)];
}

Image LodPyramid::relight(ConstImageView light, int k, int threads) const {
  const Ltm& t = level(k);
  const Size2 l0 = levels_.front().geometry().light(), lk = t.geometry().light();
  if (light.size() == lk) return vitrail::relight(t, light, threads);
  require(light.size() == l0, "LodPyramid.relight: light is ", light.width, "x", light.height, "; expected level 0's ",
          l0.width, "x", l0.height, " or level ", k, "'s ", lk.width, "x", lk.height);
  const Image pooled = poolLight(light, k);
  return vitrail::relight(t, pooled.view(), threads);
}

std::size_t LodPyramid::bytes() const {
  std::size_t b = 0;
  for (const Ltm& t : levels_) b += t.bandBytes();
  return b;
}

}  // namespace vitrail
