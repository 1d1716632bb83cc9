// SPDX-License-Identifier: Apache-2.0
// The names of the library's enums, which the Python bindings and the files use: each name
// parses back to its value, and an unknown name is an InvalidArgument naming the choices.
#include <gtest/gtest.h>

#include <string>

#include "vitrail/io/ltm_file.h"
#include "vitrail/io/manifest.h"
#include "vitrail/tiers/tiers.h"
#include "vitrail/recovery/baselines.h"
#include "vitrail/recovery/sparse.h"
#include "vitrail/simulate/noise.h"
#include "vitrail/simulate/sky.h"

using namespace vitrail;

namespace {

template <class E, class Name, class Parse>
void roundTrips(std::initializer_list<E> values, Name name, Parse parse, const std::string& listed) {
  for (E v : values) EXPECT_EQ(parse(name(v)), v) << name(v);
  try {
    parse("no such name");
    FAIL() << "accepted an unknown name";
  } catch (const InvalidArgument& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find(listed), std::string::npos) << what;
    EXPECT_NE(what.find("no such name"), std::string::npos) << what;
  }
}

}  // namespace

TEST(EnumNames, RoundTripAndNameTheChoices) {
  roundTrips({Tier::Transmittance, Tier::Homogeneous, Tier::Banded, Tier::Coded}, tierName, tierFromName,
             "transmittance, homogeneous, banded or coded");
  roundTrips({LambdaRule::Relative, LambdaRule::Fixed}, lambdaRuleName, lambdaRuleFromName,
             "lambda_rule must be 'relative' or 'fixed'");
  roundTrips({ShiftMode::Auto, ShiftMode::Average, ShiftMode::Joint}, shiftModeName, shiftModeFromName,
             "shift_mode must be 'auto', 'average' or 'joint'");
  roundTrips({SunMode::Auto, SunMode::Add, SunMode::Replace, SunMode::Keep, SunMode::None}, sunModeName,
             sunModeFromName, "'auto', 'add', 'replace', 'keep', 'none'");
  roundTrips({ManifestSide::Observations, ManifestSide::Illuminations}, manifestSideName, manifestSideFromName,
             "'observations' or 'illuminations'");
  roundTrips({EnvironmentProjection::Equirectangular, EnvironmentProjection::MirrorBall}, environmentProjectionName,
             environmentProjectionFromName, "'equirectangular' or 'mirror_ball'");
  roundTrips({ExrCompression::None, ExrCompression::Rle, ExrCompression::Zips, ExrCompression::Zip,
              ExrCompression::Piz},
             exrCompressionName, exrCompressionFromName, "'zip', 'zips', 'piz', 'rle', 'none'");
}

TEST(EnumNames, NoiseModelDescription) {
  // NoiseModel's description names its kind as Python's NoiseModel.Kind does.
  EXPECT_EQ(NoiseModel{}.describe(), "NoiseModel(kind=GAUSSIAN, level=0.01, gain=0.001, read_noise=0, clip=0, seed=0)");
  EXPECT_EQ(NoiseModel::none().describe().rfind("NoiseModel(kind=NONE, level=0,", 0), 0u);
  EXPECT_EQ(NoiseModel::poissonGaussian(0.5, 0.1, 3).describe(),
            "NoiseModel(kind=POISSON_GAUSSIAN, level=0.01, gain=0.5, read_noise=0.1, clip=0, seed=3)");
}
