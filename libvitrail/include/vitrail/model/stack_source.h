// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Random-access sources of image stacks, read region by region.
///
/// The out-of-core recovery (recovery/tiled.h) never holds a whole stack: for each camera
/// tile it asks the observation source for the tile's region of every frame, and the
/// illumination source for the light region its windows need. A source is the boundary
/// between recovery and image I/O: `MemoryStackSource` wraps arrays already in memory;
/// io/image_stack.h reads files through OpenImageIO (brackets merged, colour converted).
#pragma once

#include <string>

#include "vitrail/model/image.h"

namespace vitrail {

/// A rectangle of pixels: columns [x, x + width), rows [y, y + height).
struct Region {
  int x = 0;
  int y = 0;
  int width = 0;
  int height = 0;
  std::int64_t area() const { return std::int64_t(width) * height; }
  bool empty() const { return width <= 0 || height <= 0; }
  friend bool operator==(const Region& a, const Region& b) {
    return a.x == b.x && a.y == b.y && a.width == b.width && a.height == b.height;
  }
};

/// A stack of `frames()` images of one size and channel count, read by region.
/// Implementations must be safe to call from several threads at once for different frames.
class StackSource {
 public:
  virtual ~StackSource() = default;
  virtual int frames() const = 0;
  virtual Size2 size() const = 0;
  virtual int channels() const = 0;
  /// Writes `region` of frame `frame` into `out`, an `(region.height, region.width,
  /// channels())` image. Pixels of `region` outside the image are written as 0.
  /// \throw OutOfRange for a bad frame index; IoError/FormatError naming the file.
  virtual void read(int frame, const Region& region, ImageView out) const = 0;
  /// What frame `frame` is, for messages and provenance (a file name, "frame 12", ...).
  virtual std::string describe(int frame) const = 0;
};

/// A `StackSource` over a `(P, H, W, C)` stack in memory (not copied: the data must outlive it).
class MemoryStackSource final : public StackSource {
 public:
  explicit MemoryStackSource(ConstStackView stack) : stack_(stack) {}
  int frames() const override { return stack_.count; }
  Size2 size() const override { return stack_.size(); }
  int channels() const override { return stack_.channels; }
  void read(int frame, const Region& region, ImageView out) const override;
  std::string describe(int frame) const override;

 private:
  ConstStackView stack_;
};

/// Reads `region` of every frame of `source` into a `(P, region.height, region.width, C)` stack.
ImageStack readRegion(const StackSource& source, const Region& region, int threads = 0);

}  // namespace vitrail
