// SPDX-License-Identifier: Apache-2.0
#include "job.h"

#include <algorithm>
#include <sstream>

#include "scratch.h"
#include "vitrail/model/checksum.h"

namespace vitrail::tiled_detail {

namespace {

std::string geometryText(const BandGeometry& g) {
  std::string s = detail::concat("camera ", g.camera().width, "x", g.camera().height, " light ", g.light().width, "x",
                                 g.light().height, " window ", g.window(), " map ");
  switch (g.mapKind()) {
    case MapKind::Scaling: return s + "default";
    case MapKind::Affine:
      for (double v : g.mapping().m) s += exactText(v) + " ";
      return s;
    case MapKind::Homography:
      s += "homography ";
      for (double v : g.homography().m) s += exactText(v) + " ";
      break;
    case MapKind::Dense: {
      // The map's bits (NaN included), hashed: the descriptor stays one line per job.
      const auto& uv = g.denseMap()->uv;
      s += "dense " + hex64(fnv1a(uv.data(), uv.size() * sizeof(float))) + " ";
      break;
    }
  }
  return detail::concat(s, "offsets ", g.cameraOffset().x, " ", g.cameraOffset().y, " ", g.lightOffset().x, " ",
                        g.lightOffset().y);
}

/// Frame count, size, channels, each frame's description and a fingerprint of a small central
/// region of each (catches arrays replaced under the same description).
std::string sourceText(const char* name, const StackSource& src, int threads) {
  std::string s = detail::concat(name, " frames ", src.frames(), " size ", src.size().width, "x", src.size().height,
                                 " channels ", src.channels(), "\n");
  const Size2 sz = src.size();
  const Region probe{std::max(0, sz.width / 2 - 4), std::max(0, sz.height / 2 - 4), std::min(8, sz.width),
                     std::min(8, sz.height)};
  const ImageStack sample = readRegion(src, probe, threads);
  const std::size_t per = std::size_t(probe.area()) * src.channels();
  for (int p = 0; p < src.frames(); ++p)
    s += detail::concat(name, " ", p, " ", hex64(fnv1a(sample.data() + per * p, per * sizeof(float))), " ",
                        escape(src.describe(p)), "\n");
  return s;
}

}  // namespace

std::string jobText(const StackSource& obs, const StackSource& light, const BandGeometry& g,
                    const TiledRecoveryOptions& o, int threads) {
  std::ostringstream s;
  s << "vitrail tiled recovery job, scratch format 1\n";
  s << "geometry " << geometryText(g) << "\n";
  s << "tile " << o.tile << "\n";
  if (o.method == TiledMethod::Banded) {
    s << "method banded tolerance " << exactText(o.banded.tolerance) << " warm_start " << o.banded.warmStart
      << " saturation " << exactText(o.banded.saturation) << "\n";
  } else {
    const SparseRecoveryOptions& p = o.sparse;
    s << "method sparse mu_rule " << int(p.muRule) << " mu " << exactText(p.mu) << " mu_scale " << exactText(p.muScale)
      << " shift " << p.shift << " shift_mode " << int(p.shiftMode) << " coupled " << p.coupled << " tolerance "
      << exactText(p.tolerance) << " drop_below " << exactText(p.dropBelow) << " warm_start " << p.warmStart
      << " saturation " << exactText(p.saturation) << "\n";
    s << "prune " << p.prune << " significance " << exactText(p.pruning.significance) << " max_rss_increase "
      << exactText(p.pruning.maxRssIncrease) << " max_terms " << p.pruning.maxTerms << " weight_bits "
      << p.pruning.weightBits << "\n";
    if (p.muRule == MuRule::PerPixel)
      s << "mu_map " << p.muMap.width() << "x" << p.muMap.height() << "x" << p.muMap.channels() << " "
        << hex64(fnv1a(p.muMap.pixels().data(), p.muMap.pixels().size() * sizeof(float))) << "\n";
    const Dictionary& d = *o.dictionary;
    s << "dictionary atoms " << d.size() << " window " << d.window() << " "
      << hex64(fnv1a(d.atoms().data(), d.atoms().size() * sizeof(float))) << " "
      << hex64(fnv1a(metadataText(d.metadata()).data(), metadataText(d.metadata()).size())) << "\n";
  }
  s << sourceText("observation", obs, threads) << sourceText("illumination", light, threads);
  return s.str();
}

std::string firstDifference(const std::string& a, const std::string& b) {
  std::istringstream ia(a), ib(b);
  std::string la, lb;
  while (true) {
    const bool ga = bool(std::getline(ia, la)), gb = bool(std::getline(ib, lb));
    if (!ga && !gb) return "";
    if (!ga) la = "(nothing)";
    if (!gb) lb = "(nothing)";
    if (la != lb || !ga || !gb) return detail::concat("scratch has '", la, "', this run '", lb, "'");
  }
}

}  // namespace vitrail::tiled_detail
