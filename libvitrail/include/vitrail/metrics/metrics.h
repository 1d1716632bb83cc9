// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Quality measures the paper reports: SNR of a recovered LTM and PSNR of relit images.
#pragma once

#include "vitrail/model/image.h"
#include "vitrail/model/ltm.h"

namespace vitrail {

/// \brief The paper's SNR (Sec. VII-A): \f$ 20 \log_{10} \|T\|_F / \|T - \hat T\|_F \f$ in dB.
///
/// Both LTMs must share camera and light sizes, mapping, channels and coupling; their windows
/// may differ (the smaller is compared as the centre of the larger, the rest counting as
/// zeros). Returns +inf when they are equal.
/// \throw InvalidArgument naming what differs.
double snr(const Ltm& truth, const Ltm& estimate);

/// \brief PSNR in dB: \f$ 10 \log_{10} (\text{peak}^2 / \text{MSE}) \f$ over every pixel and channel.
///
/// `peak` ≤ 0 takes the reference's maximum. Returns +inf for identical images.
/// \throw InvalidArgument if the sizes differ or the reference is empty.
double psnr(ConstImageView image, ConstImageView reference, double peak = 0);

}  // namespace vitrail
