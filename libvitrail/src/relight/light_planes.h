// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief The light as the relighters read it: channel planes zero-padded by the half window, so
/// that every window is a plain strided block and structural zeros cost nothing; and the check
/// of a light image against an LTM's geometry. Internal to libvitrail/src/relight.
#pragma once

#include <cstddef>
#include <vector>

#include "vitrail/model/geometry.h"
#include "vitrail/model/image.h"

namespace vitrail::detail {

/// Light planes `[C_l][H_l + 2 pad][W_l + 2 pad]`, zero outside the light plane.
struct PaddedLight {
  int pad = 0, stride = 0, rows = 0, channels = 0;  // stride = W_l + 2 pad, rows = H_l + 2 pad
  std::vector<float> data;
  std::size_t planeSize() const { return std::size_t(stride) * rows; }
  const float* plane(int c) const { return data.data() + planeSize() * c; }
};

/// Fills `out` (its storage reused) with `light` padded by `pad` cells on every side.
void padLight(ConstImageView light, int pad, PaddedLight& out);

/// Throws InvalidArgument unless `light` is the geometry's light plane with `channels` or 1 channels.
void checkLight(const BandGeometry& g, int channels, ConstImageView light, const char* who);

/// Threads for one frame of about `macs` multiply-adds: each gets at least 2.5e5 (a second thread
/// costs more than a small frame's work: 32² grey band, 0.023 ms on one, 0.043 on two).
int frameThreads(double macs, int threads);

}  // namespace vitrail::detail
