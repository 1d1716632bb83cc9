// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Natural illumination ensembles (Sec. VI-B, VII-A): the light behind a window, sampled
///        from an environment map, over a time-lapse of a day or more.
///
/// Under uncontrolled acquisition the "illumination plane" is the part of the environment that
/// lies behind the window, seen from the glass (Fig. 8). This part builds that plane:
///
///  - **World axes** (Blender's): +X east, +Y north, +Z up. Directions are unit vectors;
///    azimuths are degrees from north toward east, elevations degrees above the horizon.
///  - **Equirectangular maps** use Blender's mapping: u = ½ − atan2(d_y, d_x) / 2π,
///    v = ½ + asin(d_z) / π, with v measured from the bottom; stored row 0 at the top
///    (docs/conventions.md, "Image orientation"), so image row i holds v = 1 − (i + ½) / H (the
///    zenith on top) and column j holds u = (j + ½) / W (−X at the seam, +X at the centre).
///  - **The window** (`WindowView`) looks along `normal` (from the glass toward the scene behind
///    it) with `up`; light pixel (j, i) is the direction
///    normalize(n + x r + y up'), x = (2 (j + ½) / W_l − 1) tan(fov/2), y = (1 − 2 (i + ½) / H_l)
///    tan(fov/2) H_l / W_l, r = n × up' (a pinhole at the glass: the environment is at infinity,
///    the light plane is its gnomonic projection). Each light pixel is the mean radiance over its
///    footprint (s × s stratified samples, bilinear in the map).
///  - **Units**: radiance in the map's units (Blender's HDRIs are scene-linear, roughly
///    calibrated so that a clear sky is ~1). The added sun disc has radiance
///    E_sun / Ω_sun (Ω_sun = 6.8·10⁻⁵ sr, angular radius 0.2666°), E_sun = `sunStrength` × π ×
///    the map's mean upper-hemisphere radiance (the ratio of direct normal to diffuse irradiance
///    of a clear day is ~5–10) attenuated by the air mass (Kasten–Young) with per-channel optical
///    depths (Rayleigh-like, bluer light extinguished first: the low sun turns red).
///
/// The time-lapse (`naturalIllumination`) models, per frame: the sun on its path (date,
/// latitude, local solar time), daylight level and colour temperature following the sun's
/// elevation (scaling a static HDRI relative to the elevation it was captured at), a circumsolar
/// aureole, slowly varying weather (cloud cover and turbidity, smooth in time), a drifting
/// procedural cloud layer (fBm value noise on a plane at cloud height, seeded with `CounterRng`),
/// the scene under the sky (the map's buildings, trees, ground) lit by the moving sun through
/// Lambert's cosine on a smooth random field of facet orientations, with drifting cloud shadows,
/// parallax (sub-pixel shifts of the environment), night frames (the sun well below the horizon:
/// the level falls to `nightLevel`) and frames with the sun directly behind the window. Every
/// random choice is a pure function of `seed` (counter-based), so ensembles are reproducible
/// for any thread count.
///
/// Such ensembles are ill-conditioned the way real ones are: the scene behind the window barely
/// changes, so each window's Gram \f$ L_n L_n^\top \f$ is dominated by one direction (the
/// frame's brightness); `windowConditionNumbers` measures that per channel, and
/// `channelContrast` is a knob on it per channel. How ill depends on the window and the frames:
/// for the bundled HDRIs, 1e4–1e10 in 5 x 5 windows over a day (tests/python/test_natural_light.py
/// asserts that range) and 8e8–1e11 in 9 x 9 windows over 138 frames (median per channel,
/// bench/bench_recovery_choices.py, bench/results/recovery_choices.json).
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "vitrail/model/image.h"
#include "vitrail/model/parallel.h"

namespace vitrail {

using Direction = std::array<double, 3>;

/// A sun position: degrees; azimuth from north toward east, elevation above the horizon.
struct SunPosition {
  double azimuth = 180.0;
  double elevation = 45.0;
};

/// Unit direction of (azimuth, elevation) in world axes.
Direction directionOf(const SunPosition& p);
/// (azimuth, elevation) of direction `d` (need not be unit; must not be zero).
SunPosition positionOf(const Direction& d);

/// \brief The sun's position for a day of the year (1–365, fractional allowed), a local solar
///        hour (0–24, noon = 12) and a latitude (degrees, north positive).
///
/// Declination \f$ \delta = 23.44° \sin(2\pi (284 + N)/365) \f$ and hour angle
/// \f$ h = 15° (t - 12) \f$ (Cooper 1969); accurate to about a degree, enough for lighting.
/// \throw InvalidArgument if latitude is outside [−90, 90] or a value is not finite.
SunPosition solarPosition(double dayOfYear, double solarHour, double latitude);

/// How an environment map is laid out (Blender's Environment Texture projections).
enum class EnvironmentProjection {
  Equirectangular,  ///< the mapping of the file comment
  MirrorBall,       ///< a chrome ball seen from −Y (Cycles' `direction_to_mirrorball`); u clamps
};

/// "equirectangular" / "mirror_ball" (Blender's EQUIRECTANGULAR / MIRROR_BALL, any case).
/// \throw InvalidArgument naming the unknown name and the known ones.
EnvironmentProjection environmentProjectionFromName(const std::string& name);
/// "equirectangular", "mirror_ball".
const char* environmentProjectionName(EnvironmentProjection projection);

/// \brief An equirectangular environment map (Blender's mapping, see the file comment).
class Environment {
 public:
  /// \param rgb `(H, W, 3)` scene-linear radiance, row 0 at the top (the zenith).
  /// \throw InvalidArgument if the map is not 3-channel, smaller than 4 × 2, or holds a negative
  ///        or non-finite value (naming the pixel).
  explicit Environment(Image rgb);

  const Image& image() const { return rgb_; }
  /// Bilinear radiance in direction `d` (wraps in azimuth, clamps at the poles).
  std::array<float, 3> sample(const Direction& d) const;
  /// Bilinear radiance of a map in `projection` for the lookup vector `v` (any length).
  std::array<float, 3> sample(const Direction& v, EnvironmentProjection projection) const;
  /// Map coordinates (u, v) ∈ [0, 1)² of direction d (v from the bottom).
  static std::array<double, 2> uvOf(const Direction& d);
  /// Direction of map coordinates (u, v).
  static Direction directionAt(double u, double v);

  /// Mean radiance over the upper hemisphere (solid-angle weighted), per channel.
  std::array<double, 3> hemisphereMean() const { return stats().hemisphereMean; }
  /// The brightest direction, and whether it is a sun: its luminance exceeds
  /// `sunThreshold` (100) × the median upper-hemisphere luminance.
  Direction brightest() const { return stats().brightest; }
  double peakToMedian() const { return stats().peakToMedian; }
  bool hasSun(double sunThreshold = 100.0) const { return stats().peakToMedian > sunThreshold; }
  /// A copy with the sun taken out: pixels brighter than `clipFactor` × the median sky
  /// luminance are scaled down to it (colour kept), so an analytic sun can replace it.
  Environment withoutSun(double clipFactor = 20.0) const;

 private:
  // The statistics are computed on first use (once, thread-safely) and shared by copies: an
  // environment made only to be sampled, as the Blender node does every frame, never pays for them.
  struct Stats {
    std::array<double, 3> hemisphereMean{0, 0, 0};
    Direction brightest{0, 0, 1};
    double peakToMedian = 0;
    double medianLuminance = 0;
  };
  struct LazyStats;
  const Stats& stats() const;
  Image rgb_;
  std::shared_ptr<LazyStats> stats_;
};

/// Reads an equirectangular OpenEXR file (its R, G, B channels; a missing G or B repeats R).
/// \throw IoError naming the file if it cannot be read; InvalidArgument (via Environment) for
///        bad pixels.
Environment loadEnvironment(const std::string& path);

/// The window through which the environment is seen (see the file comment).
struct WindowView {
  /// From the glass toward the scene behind it. Default: south, 20° up (a window above the
  /// street sees mostly sky).
  Direction normal{0, -0.9396926207859084, 0.3420201433256687};
  Direction up{0, 0, 1};       ///< the window's up (made orthogonal to `normal`)
  double fov = 60.0;           ///< horizontal field of view of the light plane, degrees, in (0, 170)
  double rotation = 0.0;       ///< rotation of the environment map about +Z, degrees (Blender's Z rotation)
};

/// Options of `sampleLightPlane`.
struct LightPlaneOptions {
  int samples = 4;                      ///< stratified samples per pixel and axis (s × s)
  std::array<double, 2> offset{0, 0};   ///< shift of the environment in light pixels (parallax)
  /// World direction d → lookup vector `lookup · d + lookupOffset` (row-major 3 × 3), after
  /// `WindowView::rotation`: what a Blender Mapping node in front of an Environment Texture does
  /// (the lookup normalises the vector, as Cycles does). Identity by default.
  std::array<double, 9> lookup{1, 0, 0, 0, 1, 0, 0, 0, 1};
  std::array<double, 3> lookupOffset{0, 0, 0};
  EnvironmentProjection projection = EnvironmentProjection::Equirectangular;
  int threads = 0;                      ///< rows in parallel (0 = all cores)
};

/// A copy of an equirectangular `map` box-halved (2 × 2 means) while its pixels stay smaller
/// than a light-plane sample (`pixelAngle` / `samples` radians): the mip level a light plane of
/// that resolution reads without aliasing (a 4k HDRI behind a 16² plane would otherwise be
/// point-sampled). Stops at 8 × 4. Returns the map unchanged when it is coarse enough already.
Image prefilterEnvironment(const Image& map, double pixelAngle, int samples);

/// Angular size (radians) of the light plane's central pixel: fov / W_l.
double lightPixelAngle(const WindowView& view, Size2 light);

/// Direction of light-plane position (x, y) in pixels (pixel centres at +½) for `view`.
Direction lightPlaneDirection(const WindowView& view, Size2 light, double x, double y);

/// The light plane behind the window: `(H_l, W_l, 3)`, each pixel the mean radiance of `env`
/// over its footprint.
/// \throw InvalidArgument naming a bad light size, view (zero or parallel normal/up, fov) or
///        sample count.
Image sampleLightPlane(const Environment& env, const WindowView& view, Size2 light,
                       const LightPlaneOptions& options = {});

/// How the time-lapse places the sun.
enum class SunMode {
  Auto,     ///< Replace if the map has a sun, else Add
  Add,      ///< an analytic disc on the sun's path, the map left as it is
  Replace,  ///< the map's own sun clipped out (`Environment::withoutSun`), an analytic disc added
  Keep,     ///< the map's own sun (it stays where the map has it), no disc
  None,     ///< no sun at all (the map's sun clipped out, no disc)
};
/// "auto", "add", "replace", "keep", "none".
const char* sunModeName(SunMode mode);
/// The mode named `name`. \throw InvalidArgument naming the modes.
SunMode sunModeFromName(const std::string& name);

/// Options of `naturalIllumination`.
struct NaturalIlluminationOptions {
  int frames = 105;              ///< P
  double days = 1.5;             ///< span of the time-lapse (the paper: 105 frames over 36 h)
  double startHour = 6.0;        ///< local solar hour of the first frame
  double dayOfYear = 172.0;      ///< 1–365 (172: the June solstice)
  double latitude = 46.5;        ///< degrees north (Lausanne)
  /// Daily shooting hours [from, to): frames are spread evenly over the times of the span that
  /// fall inside them. (0, 24) shoots around the clock (nights included).
  std::array<double, 2> hours{0.0, 24.0};
  WindowView view;
  SunMode sun = SunMode::Auto;
  double sunStrength = 8.0;      ///< direct normal / (π × sky mean) irradiance ratio at zenith, clear sky
  double referenceElevation = 35.0;  ///< sun elevation the static HDRI was captured at (scales daylight)
  double nightLevel = 1e-4;      ///< night radiance relative to the day
  double cloudCover = 0.35;      ///< mean cloud cover in [0, 1]
  double weatherVariability = 0.5;  ///< how much cover and turbidity wander over the span, [0, 1]
  double turbidity = 3.0;        ///< Linke-like turbidity (2 clear ... 6 hazy): optical depth of the sun's path
  double cloudScale = 1.5;       ///< cloud feature size on the cloud plane (units of cloud height)
  double windSpeed = 0.6;        ///< cloud drift, cloud heights per hour
  double parallax = 0.5;         ///< amplitude of the environment's sub-pixel shifts (light px)
  std::array<double, 3> channelContrast{1.0, 1.0, 1.0};  ///< per-channel gain of each frame's spatial detail
  std::vector<int> nightFrames;     ///< frames forced to night (sun at −20°)
  std::vector<int> sunBehindFrames; ///< frames with the sun forced inside the window's view
  std::uint64_t seed = 0;
  int samples = 4;               ///< stratified samples per light pixel and axis
  int threads = 0;
  Progress progress;
};

/// What happened in one frame.
struct FrameInfo {
  int index = 0;
  double hours = 0;          ///< time since the first frame
  double solarHour = 0;      ///< local solar time of day
  double dayOfYear = 0;
  SunPosition sun;
  double daylight = 0;       ///< sky level relative to the HDRI as captured
  double colourTemperature = 0;  ///< of the skylight, K
  double cloudCover = 0;
  double turbidity = 0;
  double sunIrradiance = 0;  ///< of the sun disc (0 when below the horizon / no disc), map units × sr
  bool night = false;        ///< sun below −6° (civil twilight over)
  bool sunBehind = false;    ///< the sun's disc lies inside the light plane
  std::string planted;       ///< "night", "sun_behind" or "" (forced by the options)
  std::array<double, 2> offset{0, 0};  ///< parallax shift, light px
  std::array<double, 3> meanRadiance{0, 0, 0};  ///< of the light plane, per channel
};

/// Condition numbers of the window Grams \f$ L_n L_n^\top \f$ of one channel (λ_max / λ_min,
/// capped at 1e16 for singular windows), over the windows examined.
struct ConditionStats {
  double median = 0, minimum = 0, maximum = 0;
  int windows = 0;
};

/// A natural illumination ensemble: `light` `(P, H_l, W_l, 3)`, one `FrameInfo` per frame, the
/// sun schedule, and the ensemble's conditioning per channel.
struct NaturalIllumination {
  ImageStack light;
  std::vector<FrameInfo> frames;
  std::array<ConditionStats, 3> condition;
  int conditionWindow = 9;  ///< window of the reported Grams (over up to 25 windows on a grid)
};

/// \brief The frame schedule alone (times, sun positions, weather, planted frames): what
///        `naturalIllumination` uses, for callers that render each frame's sky themselves
///        (Blender's sky model) and then call the per-frame overload.
/// \throw InvalidArgument naming a bad option (frames < 1, days ≤ 0, hours, latitude, a planted
///        index out of range or planted twice).
std::vector<FrameInfo> naturalSchedule(const NaturalIlluminationOptions& options);

/// \brief A time-lapse behind the window from one static HDRI, modulated per frame (see the
///        file comment). `conditionWindow` (odd, ≥ 1) is the window of the reported Grams.
NaturalIllumination naturalIllumination(const Environment& hdri, Size2 light, const NaturalIlluminationOptions& options,
                                        int conditionWindow = 9);

/// \brief A time-lapse from one physically modelled sky per frame (e.g. Blender's Sky Texture
///        rendered for each frame's sun): `skies[p]` already holds frame p's sky, sun and colour,
///        so only clouds, parallax, the contrast knob (and, for night frames, `nightLevel`) are
///        applied. `skies.size()` must equal `options.frames`.
NaturalIllumination naturalIllumination(const std::vector<std::shared_ptr<const Environment>>& skies, Size2 light,
                                        const NaturalIlluminationOptions& options, int conditionWindow = 9);

/// \brief Condition numbers of the `window × window` Grams \f$ L_n L_n^\top \f$ of each channel
///        of a stack `(P, H, W, C)`, over up to `maxWindows` windows on a regular grid inside
///        the plane. Returns C entries.
/// \throw InvalidArgument if the window is even, < 1 or larger than the plane.
std::vector<ConditionStats> windowConditionNumbers(ConstStackView light, int window = 9, int maxWindows = 64);

}  // namespace vitrail
