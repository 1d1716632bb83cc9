// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Relighting, eq. (1): \f$ y = T \ell \f$ for a banded LTM.
///
/// Shared rules: the light is an `(H_l, W_l, C_l)` image matching the LTM's light size, with
/// C_l equal to the LTM's channel count, or C_l = 1 (grey light, the same in every channel).
/// The output is `(H_c, W_c, C)`. `threads` = 0 uses every core. Each function comes in two
/// forms, as in OpenImageIO: one writes into `out` (which must have the right size), one
/// returns a new image. To relight one LTM many times, convert it once with
/// `PreparedRelighter` (relight/prepared.h): decoded float32/float16 bands, per-atom light planes
/// or a low-rank basis, chosen by a cost model.
#pragma once

#include "vitrail/model/image.h"
#include "vitrail/model/ltm.h"

namespace vitrail {

/// Writes \f$ y = T \ell \f$ into `out`.
/// \throw InvalidArgument naming the mismatched size or channel count.
void relight(const Ltm& ltm, ConstImageView light, ImageView out, int threads = 0);

/// Returns \f$ y = T \ell \f$ as a new `(H_c, W_c, C)` image.
Image relight(const Ltm& ltm, ConstImageView light, int threads = 0);

/// Relights every frame of a `(P, H_l, W_l, C_l)` stack: returns `(P, H_c, W_c, C)`.
ImageStack relightStack(const Ltm& ltm, ConstStackView lights, int threads = 0);

}  // namespace vitrail
