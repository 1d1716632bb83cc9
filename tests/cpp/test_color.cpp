// Colour management: VITRAIL's OCIO config through ColorConfig / ColorProcessor. Matrices are
// checked against published values and against an independent derivation from primaries.
#include <gtest/gtest.h>

#include <Eigen/Dense>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "vitrail/color/color.h"

using namespace vitrail;

namespace {

const ColorConfig& config() {
  static const ColorConfig cfg = ColorConfig::builtin();
  return cfg;
}

/// Applies `src -> dst` to one RGB triple.
Eigen::Vector3d convert1(const std::string& src, const std::string& dst, const Eigen::Vector3d& rgb) {
  float px[3] = {float(rgb[0]), float(rgb[1]), float(rgb[2])};
  config().processor(src, dst).apply(ImageView(px, 1, 1, 3));
  return {px[0], px[1], px[2]};
}

/// The 3x3 matrix a linear conversion applies, read off its action on the unit vectors.
Eigen::Matrix3d matrixOf(const std::string& src, const std::string& dst) {
  float px[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  config().processor(src, dst).apply(ImageView(px, 1, 3, 3));
  Eigen::Matrix3d m;
  for (int j = 0; j < 3; ++j)
    for (int i = 0; i < 3; ++i) m(i, j) = px[3 * j + i];
  return m;
}

// Independent derivation (double precision) of RGB -> XYZ D65 from primaries and whites.
Eigen::Vector3d whiteXYZ(double x, double y) { return {x / y, 1.0, (1 - x - y) / y}; }

Eigen::Matrix3d rgbToXyz(const double (&xy)[4][2]) {
  Eigen::Matrix3d p;
  for (int j = 0; j < 3; ++j) p.col(j) = whiteXYZ(xy[j][0], xy[j][1]);
  const Eigen::Vector3d s = p.inverse() * whiteXYZ(xy[3][0], xy[3][1]);
  return p * s.asDiagonal();
}

Eigen::Matrix3d bradford(const Eigen::Vector3d& src, const Eigen::Vector3d& dst) {
  Eigen::Matrix3d b;
  b << 0.8951, 0.2664, -0.1614, -0.7502, 1.7135, 0.0367, 0.0389, -0.0685, 1.0296;
  const Eigen::Vector3d gain = (b * dst).cwiseQuotient(b * src);
  return b.inverse() * gain.asDiagonal() * b;
}

constexpr double kD65[2] = {0.3127, 0.3290};
constexpr double kAces[2] = {0.32168, 0.33767};

Eigen::Matrix3d toXyzD65(const double (&xy)[4][2]) {
  const Eigen::Matrix3d m = rgbToXyz(xy);
  if (xy[3][0] == kD65[0] && xy[3][1] == kD65[1]) return m;
  return bradford(whiteXYZ(xy[3][0], xy[3][1]), whiteXYZ(kD65[0], kD65[1])) * m;
}

constexpr double kRec709[4][2] = {{0.64, 0.33}, {0.30, 0.60}, {0.15, 0.06}, {0.3127, 0.3290}};
constexpr double kRec2020[4][2] = {{0.708, 0.292}, {0.170, 0.797}, {0.131, 0.046}, {0.3127, 0.3290}};
constexpr double kP3D65[4][2] = {{0.680, 0.320}, {0.265, 0.690}, {0.150, 0.060}, {0.3127, 0.3290}};
constexpr double kProPhoto[4][2] = {{0.7347, 0.2653}, {0.1596, 0.8404}, {0.0366, 0.0001}, {0.3457, 0.3585}};
constexpr double kAP0[4][2] = {{0.7347, 0.2653}, {0.0, 1.0}, {0.0001, -0.0770}, {0.32168, 0.33767}};
constexpr double kAP1[4][2] = {{0.713, 0.293}, {0.165, 0.830}, {0.128, 0.044}, {0.32168, 0.33767}};

double srgbEncodeIec(double l) { return l <= 0.0031308 ? 12.92 * l : 1.055 * std::pow(l, 1 / 2.4) - 0.055; }

std::vector<float> randomPixels(int n, int channels, float lo, float hi, unsigned seed) {
  std::mt19937 gen(seed);
  std::uniform_real_distribution<float> u(lo, hi);
  std::vector<float> v(std::size_t(n) * channels);
  for (auto& x : v) x = u(gen);
  return v;
}

std::string tempPath(const std::string& name) {
  return (std::filesystem::temp_directory_path() / ("vitrail_test_color_" + name)).string();
}

void writeFile(const std::string& path, const std::string& text) { std::ofstream(path) << text; }

/// Sets an environment variable for a scope and restores it after.
class ScopedEnv {
 public:
  ScopedEnv(const char* name, const char* value) : name_(name) {
    if (const char* old = std::getenv(name)) old_ = old, had_ = true;
    if (value) ::setenv(name, value, 1);
    else ::unsetenv(name);
  }
  ~ScopedEnv() {
    if (had_) ::setenv(name_.c_str(), old_.c_str(), 1);
    else ::unsetenv(name_.c_str());
  }

 private:
  std::string name_, old_;
  bool had_ = false;
};

}  // namespace

TEST(ColorConfig, BuiltinHasBlenderNamesRolesDisplaysAndViews) {
  const ColorConfig& c = config();
  EXPECT_TRUE(std::filesystem::exists(c.path())) << c.path();
  const auto spaces = c.colorSpaces();
  for (const char* name : {"Linear Rec.709", "Linear Rec.2020", "ACEScg", "ACES2065-1", "sRGB", "Non-Color",
                           "Linear CIE-XYZ D65", "Linear Rec.709 (camera raw, D65)", "Display P3",
                           "Adobe RGB (1998)", "ACEScct"})
    EXPECT_NE(std::find(spaces.begin(), spaces.end(), name), spaces.end()) << name;
  EXPECT_EQ(c.role("scene_linear"), "Linear Rec.709");
  EXPECT_EQ(c.role("reference"), "Linear CIE-XYZ D65");
  EXPECT_EQ(c.role("cie_xyz_d65_interchange"), "Linear CIE-XYZ D65");
  EXPECT_EQ(c.role("aces_interchange"), "ACES2065-1");
  EXPECT_EQ(c.role("data"), "Non-Color");
  EXPECT_EQ(c.role("default"), "Linear Rec.709");
  EXPECT_EQ(c.role("no_such_role"), "");
  EXPECT_TRUE(c.isData("Non-Color"));
  EXPECT_FALSE(c.isData("sRGB"));
  EXPECT_EQ(c.displays(), (std::vector<std::string>{"sRGB", "Display P3"}));
  EXPECT_EQ(c.defaultDisplay(), "sRGB");
  EXPECT_EQ(c.views("sRGB"), (std::vector<std::string>{"Standard", "ACES 1.0 SDR-video", "Raw"}));
  EXPECT_EQ(c.defaultView("sRGB"), "Standard");
  for (const auto& s : spaces) EXPECT_FALSE(c.colorSpaceDescription(s).empty()) << s;
}

TEST(ColorConfig, AliasesAndRolesNameSpaces) {
  const ColorConfig& c = config();
  EXPECT_EQ(c.canonicalName("scene_linear"), "Linear Rec.709");
  EXPECT_EQ(c.canonicalName("Linear"), "Linear Rec.709");  // Blender 3's name
  EXPECT_EQ(c.canonicalName("lin_ap1"), "ACEScg");
  EXPECT_EQ(c.canonicalName("Raw"), "Non-Color");
  EXPECT_TRUE(c.hasColorSpace("XYZ"));
  EXPECT_FALSE(c.hasColorSpace("Linear Rec.710"));
  EXPECT_TRUE(matrixOf("scene_linear", "lin_ap1").isApprox(matrixOf("Linear Rec.709", "ACEScg"), 1e-7));
}

TEST(ColorConfig, FileRules) {
  const ColorConfig& c = config();
  EXPECT_EQ(c.colorSpaceFromFilepath("/data/window_001.exr"), "Linear Rec.709");
  EXPECT_EQ(c.colorSpaceFromFilepath("sky.HDR"), "Linear Rec.709");
  EXPECT_EQ(c.colorSpaceFromFilepath("photo.JPG"), "sRGB");
  EXPECT_EQ(c.colorSpaceFromFilepath("photo.jpeg"), "sRGB");
  EXPECT_EQ(c.colorSpaceFromFilepath("pattern.png"), "sRGB");
  EXPECT_EQ(c.colorSpaceFromFilepath("scan.tif"), "Linear Rec.709");  // the default role
}

TEST(ColorMatrix, Rec709ToXyzMatchesPublished) {
  Eigen::Matrix3d known;
  known << 0.4123908, 0.3575843, 0.1804808, 0.2126390, 0.7151687, 0.0721923, 0.0193308, 0.1191948, 0.9505322;
  const Eigen::Matrix3d m = matrixOf("Linear Rec.709", "Linear CIE-XYZ D65");
  EXPECT_LE((m - known).cwiseAbs().maxCoeff(), 1e-6) << m;
  // Luminance of white is 1: the Y row sums to 1.
  EXPECT_NEAR(m.row(1).sum(), 1.0, 1e-6);
}

TEST(ColorMatrix, Rec709ToAcescgMatchesPublishedBradford) {
  // Published (ACES/OCIO) Rec.709 -> ACEScg with Bradford D65 -> ACES white. Its last entry,
  // 0.8698151, is 5e-7 above the exact value (its row sums to 1.0000005), hence 1e-5 here;
  // the independent derivation below is held to 1e-6.
  Eigen::Matrix3d known;
  known << 0.6130974, 0.3395231, 0.0473795, 0.0701937, 0.9163539, 0.0134524, 0.0206156, 0.1095698, 0.8698151;
  const Eigen::Matrix3d m = matrixOf("Linear Rec.709", "ACEScg");
  EXPECT_LE((m - known).cwiseAbs().maxCoeff(), 1e-5) << m;
}

TEST(ColorMatrix, AllLinearSpacesMatchIndependentDerivation) {
  struct Case {
    const char* name;
    Eigen::Matrix3d toXyz;
  };
  const Case cases[] = {{"Linear Rec.709", toXyzD65(kRec709)},      {"Linear Rec.2020", toXyzD65(kRec2020)},
                        {"Linear DCI-P3 D65", toXyzD65(kP3D65)},    {"Linear ProPhoto RGB", toXyzD65(kProPhoto)},
                        {"ACES2065-1", toXyzD65(kAP0)},             {"ACEScg", toXyzD65(kAP1)},
                        {"Linear Rec.709 (camera raw, D65)", toXyzD65(kRec709)}};
  for (const auto& c : cases) {
    const Eigen::Matrix3d m = matrixOf(c.name, "Linear CIE-XYZ D65");
    EXPECT_LE((m - c.toXyz).cwiseAbs().maxCoeff(), 1e-6) << c.name << "\n" << m << "\n" << c.toXyz;
    const Eigen::Matrix3d back = matrixOf("Linear CIE-XYZ D65", c.name);
    EXPECT_LE((back - c.toXyz.inverse()).cwiseAbs().maxCoeff(), 2e-6) << c.name;
  }
  const Eigen::Matrix3d m709ToAcescg = toXyzD65(kAP1).inverse() * toXyzD65(kRec709);
  EXPECT_LE((matrixOf("Linear Rec.709", "ACEScg") - m709ToAcescg).cwiseAbs().maxCoeff(), 1e-6);
}

TEST(ColorWhite, WhiteStaysWhiteAcrossRgbSpacesAndIsD65InXyz) {
  // Chromatic adaptation (Bradford) maps the source white onto the destination white, so RGB
  // (1,1,1) stays (1,1,1) in every RGB space, ACES (white x 0.32168, y 0.33767) included; only
  // XYZ shows the white point itself.
  const Eigen::Vector3d one(1, 1, 1);
  for (const char* s : {"Linear Rec.2020", "Linear DCI-P3 D65", "Linear ProPhoto RGB", "ACEScg", "ACES2065-1",
                        "sRGB", "Display P3", "Adobe RGB (1998)", "Rec.1886"}) {
    const Eigen::Vector3d w = convert1("Linear Rec.709", s, one);
    EXPECT_LE((w - one).cwiseAbs().maxCoeff(), 1e-6) << s << ": " << w.transpose();
  }
  const Eigen::Vector3d xyz = convert1("Linear Rec.709", "Linear CIE-XYZ D65", one);
  EXPECT_LE((xyz - whiteXYZ(kD65[0], kD65[1])).cwiseAbs().maxCoeff(), 1e-6) << xyz.transpose();
  EXPECT_NEAR(xyz[1], 1.0, 1e-6);  // luminance of Rec.709 white
  // Without adaptation ACES white would not be D65: the config's ACES spaces do adapt.
  EXPECT_GT((whiteXYZ(kAces[0], kAces[1]) - whiteXYZ(kD65[0], kD65[1])).norm(), 1e-2);
}

TEST(ColorRoundTrip, LinearRec709ThroughEverySpaceAndBack) {
  const int n = 4096;
  const auto original = randomPixels(n, 3, 0.f, 4.f, 7);
  // Relative to the pixel's largest value. A float32 log value holds linear values to about
  // 17.52 ln2 2^-24 = 7e-7 relative per ulp (ACEScct), hence the looser log tolerances.
  struct Case {
    const char* space;
    double tolerance;
  };
  const Case cases[] = {{"ACEScg", 1e-6},          {"Linear Rec.2020", 1e-6},  {"Linear CIE-XYZ D65", 1e-6},
                        {"sRGB", 1e-6},            {"ACES2065-1", 1e-6},       {"Display P3", 1e-6},
                        {"Adobe RGB (1998)", 1e-6}, {"Linear ProPhoto RGB", 1e-6}, {"Rec.1886", 1e-6},
                        {"ACEScct", 3e-6},         {"Linear DCI-P3 D65", 1e-6}, {"S-Log3 S-Gamut3.Cine", 1e-5},
                        {"ARRI LogC3 (EI800)", 1e-5}, {"V-Log V-Gamut", 1e-5}, {"Log3G10 REDWideGamutRGB", 1e-5},
                        {"CanonLog3 CinemaGamut D55", 1e-5}, {"S-Log3 S-Gamut3", 1e-5}};
  for (const auto& c : cases) {
    std::vector<float> px = original;
    ImageView img(px.data(), 64, 64, 3);
    config().processor("Linear Rec.709", c.space).apply(img);
    config().processor(c.space, "Linear Rec.709").apply(img);
    double worst = 0;
    for (int i = 0; i < n; ++i) {
      const float* a = &original[3 * i];
      const double scale = std::max({a[0], a[1], a[2], 1e-3f});
      for (int k = 0; k < 3; ++k) worst = std::max(worst, std::abs(px[3 * i + k] - a[k]) / scale);
    }
    EXPECT_LE(worst, c.tolerance) << c.space;
  }
}

TEST(ColorCurve, SrgbEncodingIsThePiecewiseFormula) {
  // OCIO's sRGB (ExponentWithLinear 2.4 / 0.055, as Blender's) uses the C1-continuous toe:
  // equal to IEC 61966-2-1 from 0.0031308 up, within 1e-5 below (see vitrail.ocio).
  std::vector<float> lin;
  for (int i = 0; i <= 4000; ++i) lin.push_back(float(i) / 4000.f);
  lin.push_back(0.0031308f);
  lin.push_back(0.18f);
  std::vector<float> px;
  for (float v : lin) px.insert(px.end(), {v, v, v});
  config().processor("Linear Rec.709", "sRGB").apply(ImageView(px.data(), 1, int(lin.size()), 3));
  for (std::size_t i = 0; i < lin.size(); ++i) {
    const double want = srgbEncodeIec(lin[i]);
    EXPECT_NEAR(px[3 * i], want, lin[i] >= 0.0031308f ? 1e-6 * want + 1e-7 : 1e-5) << lin[i];
  }
  EXPECT_NEAR(px[3 * (lin.size() - 2)], 1.055 * std::pow(0.0031308, 1 / 2.4) - 0.055, 1e-7);
  EXPECT_NEAR(px[3 * (lin.size() - 2)], 12.92 * 0.0031308, 1e-7);  // the formula's two branches meet
  EXPECT_NEAR(px[3 * (lin.size() - 1)], 1.055 * std::pow(0.18, 1 / 2.4) - 0.055, 1e-6 * 0.4613561);
}

TEST(ColorCurve, AcescctIsTheSpecification) {
  // S-2016-001, from linear ACEScg.
  auto cct = [](double x) {
    return x <= 0.0078125 ? 10.5402377416545 * x + 0.0729055341958355 : (std::log2(x) + 9.72) / 17.52;
  };
  for (double x : {0.0, 0.001, 0.0078125, 0.01, 0.18, 1.0, 16.0, 222.0}) {
    const Eigen::Vector3d v = convert1("ACEScg", "ACEScct", Eigen::Vector3d::Constant(x));
    EXPECT_NEAR(v[0], cct(x), 1e-6) << x;
  }
  EXPECT_NEAR(convert1("ACEScg", "ACEScct", Eigen::Vector3d::Constant(0.18))[1], 0.4135884, 1e-6);
}

TEST(ColorData, NonColorIsNeverConverted) {
  std::vector<float> px = {0.25f, -3.f, 1e20f, std::numeric_limits<float>::infinity(), 0.f, 7.f};
  px.push_back(std::numeric_limits<float>::quiet_NaN());
  px.push_back(0.5f);
  px.push_back(2.f);
  const std::vector<float> before = px;
  for (const char* other : {"sRGB", "ACEScg", "Linear CIE-XYZ D65", "Non-Color"}) {
    for (auto proc : {config().processor("Non-Color", other), config().processor(other, "Non-Color")}) {
      EXPECT_TRUE(proc.isNoOp()) << other;
      proc.apply(ImageView(px.data(), 1, 3, 3));
      EXPECT_EQ(std::memcmp(px.data(), before.data(), px.size() * sizeof(float)), 0) << other;
    }
  }
  EXPECT_TRUE(config().processor("Linear Rec.709", "scene_linear").isNoOp());
  EXPECT_FALSE(config().processor("Linear Rec.709", "ACEScg").isNoOp());
}

TEST(ColorProcessor, AlphaPassesThroughAndRgbMatchesThreeChannels) {
  auto rgba = randomPixels(256, 4, -0.5f, 4.f, 11);
  std::vector<float> rgb;
  for (int i = 0; i < 256; ++i) rgb.insert(rgb.end(), {rgba[4 * i], rgba[4 * i + 1], rgba[4 * i + 2]});
  const auto before = rgba;
  const ColorProcessor p = config().processor("Linear Rec.709", "sRGB");
  p.apply(ImageView(rgba.data(), 16, 16, 4));
  p.apply(ImageView(rgb.data(), 16, 16, 3));
  for (int i = 0; i < 256; ++i) {
    EXPECT_EQ(rgba[4 * i + 3], before[4 * i + 3]);
    for (int k = 0; k < 3; ++k) EXPECT_EQ(rgba[4 * i + k], rgb[3 * i + k]);
  }
}

TEST(ColorProcessor, RejectsOtherChannelCounts) {
  std::vector<float> px(5 * 4, 0.5f);
  const ColorProcessor p = config().processor("Linear Rec.709", "ACEScg");
  for (int c : {1, 2, 5}) EXPECT_THROW(p.apply(ImageView(px.data(), 1, 4 / c + 1, c)), InvalidArgument) << c;
  EXPECT_NO_THROW(p.apply(ImageView(nullptr, 0, 0, 3)));
  EXPECT_THROW(p.apply(ImageView(px.data(), 1, 1, 3), -1), InvalidArgument);
}

TEST(ColorProcessor, ThreadedApplyEqualsSerialAndSharesSafely) {
  const int h = 301, w = 517;
  const auto original = randomPixels(h * w, 4, 0.f, 4.f, 3);
  const ColorProcessor p = config().processor("ACES2065-1", "sRGB");
  std::vector<float> serial = original, threaded = original;
  p.apply(ImageView(serial.data(), h, w, 4), 1);
  p.apply(ImageView(threaded.data(), h, w, 4), 0);
  EXPECT_EQ(serial, threaded);
  // One processor used by several threads at once.
  std::vector<std::vector<float>> outs(4, original);
  std::vector<std::thread> pool;
  for (auto& o : outs) pool.emplace_back([&p, &o] { p.apply(ImageView(o.data(), h, w, 4), 1); });
  for (auto& t : pool) t.join();
  for (const auto& o : outs) EXPECT_EQ(o, serial);
  // convert() gives a new image and leaves its input alone.
  const Image img = config().convert(ConstImageView(original.data(), h, w, 4), "ACES2065-1", "sRGB");
  EXPECT_EQ(img.pixels(), serial);
}

TEST(ColorDisplay, PreviewsAreClampedAndMatchTheViewSpace) {
  std::vector<float> px = {0.18f, 0.5f, 1.f, 4.f, -1.f, 100.f, std::numeric_limits<float>::quiet_NaN(), 0.f, 0.02f};
  auto standard = px, raw = px, bySpace = px;
  config().applyDisplay(ImageView(standard.data(), 1, 3, 3), "Linear Rec.709", "sRGB", "Standard");
  config().applyDisplay(ImageView(raw.data(), 1, 3, 3), "Linear Rec.709", "sRGB", "Raw");
  config().processor("Linear Rec.709", "sRGB").apply(ImageView(bySpace.data(), 1, 3, 3));
  for (std::size_t i = 0; i < px.size(); ++i) {
    for (float v : {standard[i], raw[i]}) {
      EXPECT_GE(v, 0.f) << i;
      EXPECT_LE(v, 1.f) << i;
    }
    if (std::isfinite(bySpace[i])) {
      EXPECT_EQ(standard[i], std::min(1.f, std::max(0.f, bySpace[i]))) << i;
    }
    if (std::isfinite(px[i])) {
      EXPECT_EQ(raw[i], std::min(1.f, std::max(0.f, px[i]))) << i;
    }
  }
  EXPECT_EQ(standard[6], 0.f);  // NaN
  auto dflt = px;
  config().applyDisplay(ImageView(dflt.data(), 1, 3, 3), "Linear Rec.709", "sRGB");
  EXPECT_EQ(dflt, standard);  // the default view is Standard
}

TEST(ColorDisplay, AcesViewToneMapsNeutralsMonotonically) {
  const float greys[] = {0.f, 0.01f, 0.18f, 1.f, 4.f, 16.f, 100.f, 1e4f};
  for (const char* display : {"sRGB", "Display P3"}) {
    std::vector<float> px;
    for (float g : greys) px.insert(px.end(), {g, g, g});
    config().applyDisplay(ImageView(px.data(), 1, 8, 3), "Linear Rec.709", display, "ACES 1.0 SDR-video");
    for (int i = 0; i < 8; ++i) {
      EXPECT_NEAR(px[3 * i], px[3 * i + 1], 1e-5) << display << " " << greys[i];  // neutral stays neutral
      EXPECT_NEAR(px[3 * i], px[3 * i + 2], 1e-5) << display << " " << greys[i];
      if (i) {
        EXPECT_GE(px[3 * i], px[3 * (i - 1)]) << display << " " << greys[i];
      }
    }
    EXPECT_NEAR(px[0], 0.f, 1e-6);
    EXPECT_NEAR(px[6], 0.356f, 0.01f) << display;  // ACES 1.0 puts scene mid grey near 0.356 (sRGB-encoded)
    EXPECT_LT(px[3 * 4], 0.97f) << display;        // 4x diffuse white still below peak
    EXPECT_EQ(px[3 * 7], 1.f) << display;
  }
}

TEST(ColorErrors, UnknownSpaceDisplayOrViewNamesItAndListsChoices) {
  try {
    config().processor("Linear Rec.710", "ACEScg");
    FAIL() << "no throw";
  } catch (const InvalidArgument& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("'Linear Rec.710'"), std::string::npos) << m;
    EXPECT_NE(m.find("available"), std::string::npos) << m;
    EXPECT_NE(m.find("'ACEScg'"), std::string::npos) << m;
  }
  EXPECT_THROW(config().processor("sRGB", "nope"), InvalidArgument);
  try {
    config().displayProcessor("sRGB", "Cinema", "Standard");
    FAIL() << "no throw";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("'Display P3'"), std::string::npos) << e.what();
  }
  try {
    config().displayProcessor("sRGB", "sRGB", "AgX");
    FAIL() << "no throw";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("'Standard'"), std::string::npos) << e.what();
  }
  EXPECT_THROW(config().views("Cinema"), InvalidArgument);
}

TEST(ColorErrors, UnreadableConfigIsIoErrorInvalidIsFormatError) {
  const std::string missing = tempPath("missing.ocio");
  std::remove(missing.c_str());
  try {
    ColorConfig c(missing);
    FAIL() << "no throw";
  } catch (const IoError& e) {
    EXPECT_NE(std::string(e.what()).find(missing), std::string::npos) << e.what();
  }
  EXPECT_THROW(ColorConfig(std::filesystem::temp_directory_path().string()), IoError);

  const std::string garbage = tempPath("garbage.ocio");
  writeFile(garbage, "this: [is not, an OCIO config\n");
  EXPECT_THROW(ColorConfig c(garbage), FormatError);
  // Blender 5's config is profile 2.4, which OCIO 2.1 refuses: a FormatError, not a crash.
  const std::string tooNew = tempPath("too_new.ocio");
  writeFile(tooNew, "ocio_profile_version: 2.4\nroles: {}\ncolorspaces: []\n");
  EXPECT_THROW(ColorConfig c(tooNew), FormatError);
  // Read but inconsistent: a role naming a space that does not exist.
  const std::string bad = tempPath("bad_role.ocio");
  writeFile(bad,
            "ocio_profile_version: 2\nroles:\n  scene_linear: Nowhere\n  default: raw\n"
            "displays:\n  sRGB:\n    - !<View> {name: Raw, colorspace: raw}\n"
            "colorspaces:\n  - !<ColorSpace>\n    name: raw\n    isdata: true\n");
  EXPECT_THROW(ColorConfig c(bad), FormatError);
  for (const auto& p : {garbage, tooNew, bad}) std::remove(p.c_str());
}

TEST(ColorConfig, CurrentFollowsVitrailOcioThenOcioThenBuiltin) {
  const std::string builtin = ColorConfig::builtinPath();
  const std::string copy = tempPath("copy.ocio");
  std::filesystem::copy_file(builtin, copy, std::filesystem::copy_options::overwrite_existing);
  {
    ScopedEnv a("VITRAIL_OCIO", nullptr), b("OCIO", nullptr);
    std::string source;
    EXPECT_EQ(ColorConfig::currentPath(&source), builtin);
    EXPECT_EQ(source, "builtin");
    EXPECT_EQ(ColorConfig::current().path(), builtin);
  }
  {
    ScopedEnv a("VITRAIL_OCIO", nullptr), b("OCIO", copy.c_str());
    EXPECT_EQ(ColorConfig::current().path(), copy);
  }
  {
    ScopedEnv a("VITRAIL_OCIO", copy.c_str()), b("OCIO", "/nonexistent/config.ocio");
    std::string source;
    EXPECT_EQ(ColorConfig::currentPath(&source), copy);
    EXPECT_EQ(source, "VITRAIL_OCIO");
    EXPECT_EQ(ColorConfig::current().path(), copy);
  }
  {
    ScopedEnv a("VITRAIL_OCIO", "/nonexistent/config.ocio");
    try {
      ColorConfig::current();
      FAIL() << "no throw";
    } catch (const IoError& e) {
      EXPECT_NE(std::string(e.what()).find("VITRAIL_OCIO"), std::string::npos) << e.what();
    }
  }
  std::remove(copy.c_str());
}
