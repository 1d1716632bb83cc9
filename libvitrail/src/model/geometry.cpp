// SPDX-License-Identifier: Apache-2.0
#include "vitrail/model/geometry.h"

#include <algorithm>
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
  // Windows must stay clear of kBlindAnchor, and anchors of int arithmetic.
  require(window < (1 << 20) && light.width < (1 << 26) && light.height < (1 << 26),
          "BandGeometry: window or light size too large");
}

// floor(t) as an int anchor; clamped so that wild maps cannot overflow int (such windows lie
// outside anyway).
int clampFloor(double t) {
  const double lim = double(1 << 27);
  return int(std::floor(std::max(-lim, std::min(lim, t))));
}
}  // namespace

const char* mapKindName(MapKind k) {
  switch (k) {
    case MapKind::Scaling: return "scaling";
    case MapKind::Affine: return "affine";
    case MapKind::Homography: return "homography";
    case MapKind::Dense: return "dense";
  }
  return "?";
}

BandGeometry::BandGeometry(Size2 camera, Size2 light, int window)
    : camera_(camera), light_(light), window_(window) {
  checkSizes(camera, light, window);
}

BandGeometry::BandGeometry(Size2 camera, Size2 light, int window, const Affine2& cameraToLight)
    : camera_(camera), light_(light), window_(window), kind_(MapKind::Affine), affine_(cameraToLight) {
  checkSizes(camera, light, window);
  for (double v : cameraToLight.m)
    require(std::isfinite(v), "BandGeometry: affine map has a non-finite coefficient");
}

namespace {
void checkHomography(const Homography2& hm) {
  const auto& h = hm.m;
  for (double v : h) require(std::isfinite(v), "BandGeometry: homography has a non-finite coefficient");
  const double det = h[0] * (h[4] * h[8] - h[5] * h[7]) - h[1] * (h[3] * h[8] - h[5] * h[6]) +
                     h[2] * (h[3] * h[7] - h[4] * h[6]);
  double scale = 0;
  for (double v : h) scale = std::max(scale, std::abs(v));
  require(scale > 0 && std::abs(det) > 1e-14 * scale * scale * scale, "BandGeometry: homography is singular");
}
}  // namespace

BandGeometry::BandGeometry(Size2 camera, Size2 light, int window, const Homography2& cameraToLight,
                           Offset2 cameraOffset, Offset2 lightOffset)
    : camera_(camera), light_(light), window_(window), kind_(MapKind::Homography), homography_(cameraToLight),
      cameraOffset_(cameraOffset), lightOffset_(lightOffset) {
  checkSizes(camera, light, window);
  checkHomography(homography_);
}

BandGeometry::BandGeometry(Size2 camera, Size2 light, int window, const Homography2& cameraToLight)
    : camera_(camera), light_(light), window_(window), kind_(MapKind::Homography), homography_(cameraToLight) {
  checkSizes(camera, light, window);
  checkHomography(homography_);
  auto& h = homography_.m;
  // Homogeneous: fix the sign so that w' > 0 at the camera's centre (the side the camera sees).
  const double wc = h[6] * camera.width * 0.5 + h[7] * camera.height * 0.5 + h[8];
  require(wc != 0, "BandGeometry: homography sends the camera's centre to infinity");
  if (wc < 0)
    for (double& v : h) v = -v;
}

BandGeometry::BandGeometry(Size2 camera, Size2 light, int window, std::shared_ptr<const DenseMap> cameraToLight)
    : camera_(camera), light_(light), window_(window), kind_(MapKind::Dense), dense_(std::move(cameraToLight)) {
  checkSizes(camera, light, window);
  require(dense_ != nullptr, "BandGeometry: the dense map is null");
  require(dense_->size == camera, "BandGeometry: the dense map is ", dense_->size.width, "x", dense_->size.height,
          ", the camera ", camera.width, "x", camera.height);
  require(dense_->uv.size() == std::size_t(camera.area()) * 2, "BandGeometry: the dense map holds ",
          dense_->uv.size(), " values, expected ", camera.area() * 2);
  for (std::size_t i = 0; i < dense_->uv.size(); i += 2) {
    const float u = dense_->uv[i], v = dense_->uv[i + 1];
    const std::int64_t p = std::int64_t(i / 2);
    require(std::isnan(u) == std::isnan(v), "BandGeometry: dense map at camera pixel (", p % camera.width, ", ",
            p / camera.width, ") has one coordinate NaN and not the other");
    require(!std::isinf(u) && !std::isinf(v), "BandGeometry: dense map at camera pixel (", p % camera.width, ", ",
            p / camera.width, ") is infinite");
  }
}

Affine2 BandGeometry::mapping() const {
  if (kind_ == MapKind::Affine) return affine_;
  require(kind_ == MapKind::Scaling, "BandGeometry: a ", mapKindName(kind_), " map has no affine form");
  Affine2 a;
  a.m = {double(light_.width) / camera_.width, 0, 0, 0, double(light_.height) / camera_.height, 0};
  return a;
}

Homography2 BandGeometry::homography() const {
  if (kind_ == MapKind::Homography) return homography_;
  require(kind_ != MapKind::Dense, "BandGeometry: a dense map has no homography form");
  const Affine2 a = mapping();
  return Homography2{{a.m[0], a.m[1], a.m[2], a.m[3], a.m[4], a.m[5], 0, 0, 1}};
}

bool BandGeometry::sameMap(const BandGeometry& o) const {
  if (camera_ != o.camera_ || light_ != o.light_) return false;
  if (isAffine() && o.isAffine()) return mapping() == o.mapping();
  if (kind_ != o.kind_ || !(cameraOffset_ == o.cameraOffset_) ||
      !(lightOffset_ == o.lightOffset_))
    return false;
  switch (kind_) {
    case MapKind::Scaling: return true;
    case MapKind::Affine: return affine_ == o.affine_;
    case MapKind::Homography: return homography_ == o.homography_;
    case MapKind::Dense: {
      if (dense_ == o.dense_) return true;
      // Bitwise, so that NaN entries compare equal.
      const auto &a = dense_->uv, &b = o.dense_->uv;
      return a.size() == b.size() && std::equal(a.begin(), a.end(), b.begin(), [](float p, float q) {
               return p == q || (std::isnan(p) && std::isnan(q));
             });
    }
  }
  return false;
}

std::array<double, 2> BandGeometry::lightPosition(int x, int y) const {
  constexpr double nan = std::numeric_limits<double>::quiet_NaN();
  if (kind_ == MapKind::Dense) {
    const float* p = dense_->uv.data() + 2 * (std::size_t(y) * camera_.width + x);
    return {double(p[0]) - lightOffset_.x, double(p[1]) - lightOffset_.y};
  }
  const double cx = x + 0.5, cy = y + 0.5;
  if (kind_ == MapKind::Homography) {
    const auto& h = homography_.m;
    const double X = cx + cameraOffset_.x, Y = cy + cameraOffset_.y;
    const double w = h[6] * X + h[7] * Y + h[8];
    if (!(w > 0)) return {nan, nan};
    return {(h[0] * X + h[1] * Y + h[2]) / w - lightOffset_.x, (h[3] * X + h[4] * Y + h[5]) / w - lightOffset_.y};
  }
  const Affine2 a = mapping();
  return {a.m[0] * cx + a.m[1] * cy + a.m[2], a.m[3] * cx + a.m[4] * cy + a.m[5]};
}

bool BandGeometry::seesLight(int x, int y) const {
  if (kind_ == MapKind::Dense) return !std::isnan(dense_->uv[2 * (std::size_t(y) * camera_.width + x)]);
  if (kind_ != MapKind::Homography) return true;
  const auto& h = homography_.m;
  return h[6] * (x + 0.5 + cameraOffset_.x) + h[7] * (y + 0.5 + cameraOffset_.y) + h[8] > 0;
}

std::int64_t BandGeometry::blindPixels() const {
  if (isAffine()) return 0;
  std::int64_t n = 0;
  for (int y = 0; y < camera_.height; ++y)
    for (int x = 0; x < camera_.width; ++x) n += !seesLight(x, y);
  return n;
}

Anchor BandGeometry::anchor(int x, int y) const {
  if (x < 0 || y < 0 || x >= camera_.width || y >= camera_.height)
    throw OutOfRange(detail::concat("BandGeometry::anchor: camera pixel (", x, ", ", y,
                                    ") outside ", camera_.width, "x", camera_.height));
  if (kind_ == MapKind::Scaling) {
    // floor((x + 1/2) W_l / W_c) without rounding error: ((2x + 1) W_l) div (2 W_c).
    const std::int64_t ax = ((2 * std::int64_t(x) + 1) * light_.width) / (2 * std::int64_t(camera_.width));
    const std::int64_t ay = ((2 * std::int64_t(y) + 1) * light_.height) / (2 * std::int64_t(camera_.height));
    return {int(ax), int(ay)};
  }
  if (kind_ == MapKind::Affine) {
    const auto uv = lightPosition(x, y);
    return {clampFloor(uv[0]), clampFloor(uv[1])};
  }
  // Homography and dense: the floor in the map's own frame, then the integer light offset, so
  // that crops and tiles reproduce their parent's anchors exactly.
  double u, v;
  if (kind_ == MapKind::Dense) {
    const float* p = dense_->uv.data() + 2 * (std::size_t(y) * camera_.width + x);
    if (std::isnan(p[0])) return {kBlindAnchor, kBlindAnchor};
    u = p[0], v = p[1];
  } else {
    const auto& h = homography_.m;
    const double X = x + 0.5 + cameraOffset_.x, Y = y + 0.5 + cameraOffset_.y;
    const double w = h[6] * X + h[7] * Y + h[8];
    if (!(w > 0)) return {kBlindAnchor, kBlindAnchor};
    u = (h[0] * X + h[1] * Y + h[2]) / w, v = (h[3] * X + h[4] * Y + h[5]) / w;
  }
  return {clampFloor(u) - lightOffset_.x, clampFloor(v) - lightOffset_.y};
}

void BandGeometry::anchorRow(int y, int x0, int n, Anchor* out) const {
  if (n <= 0) return;
  if (y < 0 || y >= camera_.height || x0 < 0 || n > camera_.width - x0)
    throw OutOfRange(detail::concat("BandGeometry::anchorRow: camera pixels (", x0, "…", std::int64_t(x0) + n - 1,
                                    ", ", y, ") outside ", camera_.width, "x", camera_.height));
  if (kind_ != MapKind::Scaling) {
    for (int i = 0; i < n; ++i) out[i] = anchor(x0 + i, y);
    return;
  }
  // ax = ((2x + 1) W_l) div (2 W_c): the numerator grows by 2 W_l a pixel, so quotient and
  // remainder step by (2 W_l) div (2 W_c) and its remainder, carrying once at most.
  const std::int64_t den = 2 * std::int64_t(camera_.width), step = 2 * std::int64_t(light_.width);
  const std::int64_t num = (2 * std::int64_t(x0) + 1) * light_.width, qs = step / den, rs = step % den;
  std::int64_t q = num / den, r = num % den;
  const int ay = int(((2 * std::int64_t(y) + 1) * light_.height) / (2 * std::int64_t(camera_.height)));
  for (int i = 0; i < n; ++i) {
    out[i] = {int(q), ay};
    q += qs;
    r += rs;
    if (r >= den) {
      r -= den;
      ++q;
    }
  }
}

BandGeometry BandGeometry::withWindow(int window) const {
  BandGeometry g = *this;
  checkSizes(camera_, light_, window);
  g.window_ = window;
  return g;
}

BandGeometry BandGeometry::cropped(int x0, int y0, Size2 camera, int lightX0, int lightY0, Size2 light) const {
  if (camera.width < 1 || camera.height < 1 || x0 < 0 || y0 < 0 || x0 > camera_.width - camera.width ||
      y0 > camera_.height - camera.height)
    throw OutOfRange(detail::concat("BandGeometry::cropped: region (x0=", x0, ", y0=", y0, ", width=", camera.width,
                                    ", height=", camera.height, ") is empty or leaves the ", camera_.width, "x",
                                    camera_.height, " camera"));
  require(!isAffine(), "BandGeometry::cropped: affine maps are cropped by cropGeometry");
  checkSizes(camera, light, window_);
  BandGeometry g = *this;
  g.camera_ = camera;
  g.light_ = light;
  g.lightOffset_ = {lightOffset_.x + lightX0, lightOffset_.y + lightY0};
  if (kind_ == MapKind::Homography) {
    g.cameraOffset_ = {cameraOffset_.x + x0, cameraOffset_.y + y0};
  } else {
    // Slice the dense map: copies values, no arithmetic, so positions stay bit-identical.
    auto sub = std::make_shared<DenseMap>();
    sub->size = camera;
    sub->uv.resize(std::size_t(camera.area()) * 2);
    for (int y = 0; y < camera.height; ++y) {
      const float* src = dense_->uv.data() + 2 * (std::size_t(y + y0) * camera_.width + x0);
      std::copy(src, src + 2 * camera.width, sub->uv.data() + 2 * std::size_t(y) * camera.width);
    }
    g.dense_ = std::move(sub);
  }
  return g;
}

BandGeometry BandGeometry::withOffsets(Offset2 camera, Offset2 light) const {
  require(!isAffine(), "BandGeometry::withOffsets: affine maps carry no offsets");
  require(kind_ != MapKind::Dense || camera == Offset2{}, "BandGeometry::withOffsets: a dense map has no camera offset");
  BandGeometry g = *this;
  g.cameraOffset_ = camera;
  g.lightOffset_ = light;
  return g;
}

std::string BandGeometry::describe() const {
  std::ostringstream os;
  os << "BandGeometry(camera=" << camera_.width << "x" << camera_.height << ", light=" << light_.width << "x"
     << light_.height << ", window=" << window_;
  if (kind_ == MapKind::Affine) {
    os << ", affine=[";
    for (int i = 0; i < 6; ++i) os << (i ? ", " : "") << affine_.m[i];
    os << "]";
  } else if (kind_ == MapKind::Homography) {
    os << ", homography=[";
    for (int i = 0; i < 9; ++i) os << (i ? ", " : "") << homography_.m[i];
    os << "]";
  } else if (kind_ == MapKind::Dense) {
    os << ", dense map, " << blindPixels() << " pixels see no light";
  }
  if (!(cameraOffset_ == Offset2{})) os << ", camera offset=(" << cameraOffset_.x << ", " << cameraOffset_.y << ")";
  if (!(lightOffset_ == Offset2{})) os << ", light offset=(" << lightOffset_.x << ", " << lightOffset_.y << ")";
  os << ")";
  return os.str();
}

bool operator==(const BandGeometry& a, const BandGeometry& b) {
  return a.window_ == b.window_ && a.kind_ == b.kind_ && a.sameMap(b);
}

}  // namespace vitrail
