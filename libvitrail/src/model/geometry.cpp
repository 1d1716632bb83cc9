// SPDX-License-Identifier: Apache-2.0
#include "vitrail/model/geometry.h"

#include <cmath>
#include <limits>
#include <sstream>

namespace vitrail {

namespace {
void checkSizes(Size2 camera, Size2 light, int window) {
  require(camera.width > 0 && camera.height > 0, "BandGeometry: camera size must be positive, got ",
          camera.width, "x", camera.height);
  require(light.width > 0 && light.height > 0, "BandGeometry: light size must be positive, got ",
          light.width, "x", light.height);
  require(window > 0 && window % 2 == 1, "BandGeometry: window width must be a positive odd number, got ",
          window);
  // Flat indices are int64, but per-axis coordinates are int: keep products of sizes sane.
  require(camera.area() < (std::int64_t(1) << 40) && light.area() < (std::int64_t(1) << 40),
          "BandGeometry: sizes too large");
}
}  // namespace

BandGeometry::BandGeometry(Size2 camera, Size2 light, int window)
    : camera_(camera), light_(light), window_(window) {
  checkSizes(camera, light, window);
}

BandGeometry::BandGeometry(Size2 camera, Size2 light, int window, const Affine2& cameraToLight)
    : camera_(camera), light_(light), window_(window), affine_(cameraToLight) {
  checkSizes(camera, light, window);
  for (double v : cameraToLight.m)
    require(std::isfinite(v), "BandGeometry: affine map has a non-finite coefficient");
}

Affine2 BandGeometry::mapping() const {
  if (affine_) return *affine_;
  Affine2 a;
  a.m = {double(light_.width) / camera_.width, 0, 0, 0, double(light_.height) / camera_.height, 0};
  return a;
}

std::array<double, 2> BandGeometry::lightPosition(int x, int y) const {
  const Affine2 a = mapping();
  const double cx = x + 0.5, cy = y + 0.5;
  return {a.m[0] * cx + a.m[1] * cy + a.m[2], a.m[3] * cx + a.m[4] * cy + a.m[5]};
}

Anchor BandGeometry::anchor(int x, int y) const {
  if (x < 0 || y < 0 || x >= camera_.width || y >= camera_.height)
    throw OutOfRange(detail::concat("BandGeometry::anchor: camera pixel (", x, ", ", y,
                                    ") outside ", camera_.width, "x", camera_.height));
  if (!affine_) {
    // floor((x + 1/2) W_l / W_c) without rounding error: ((2x + 1) W_l) div (2 W_c).
    const std::int64_t ax = ((2 * std::int64_t(x) + 1) * light_.width) / (2 * std::int64_t(camera_.width));
    const std::int64_t ay = ((2 * std::int64_t(y) + 1) * light_.height) / (2 * std::int64_t(camera_.height));
    return {int(ax), int(ay)};
  }
  const auto uv = lightPosition(x, y);
  // Clamp so that wild affine maps cannot overflow int; such windows lie outside anyway.
  auto clampFloor = [](double t) {
    const double lim = double(std::numeric_limits<int>::max() / 2);
    return int(std::floor(std::max(-lim, std::min(lim, t))));
  };
  return {clampFloor(uv[0]), clampFloor(uv[1])};
}

BandGeometry BandGeometry::withWindow(int window) const {
  return affine_ ? BandGeometry(camera_, light_, window, *affine_) : BandGeometry(camera_, light_, window);
}

std::string BandGeometry::describe() const {
  std::ostringstream os;
  os << "BandGeometry(camera=" << camera_.width << "x" << camera_.height << ", light=" << light_.width << "x"
     << light_.height << ", window=" << window_;
  if (affine_) {
    os << ", affine=[";
    for (int i = 0; i < 6; ++i) os << (i ? ", " : "") << affine_->m[i];
    os << "]";
  }
  os << ")";
  return os.str();
}

bool operator==(const BandGeometry& a, const BandGeometry& b) {
  return a.camera_ == b.camera_ && a.light_ == b.light_ && a.window_ == b.window_ && a.affine_ == b.affine_;
}

}  // namespace vitrail
